"""The report's plots of measured numbers: the per-horizon curves in small panels and the
MSE-against-Image-Similarity scatter plot. Rows are grouped and drawn as
:mod:`dynocc.viz.rows` says, so a row looks the same in both."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter  # noqa: E402

from dynocc.viz.rows import GROUP_TITLES, best_row, entry_of, row_groups, row_styles  # noqa: E402


def metric_title(metric) -> str:
    """A panel's title: the metric's ``label``, with ``log scale`` noted where it has one
    (e.g. ``"Image Similarity (cells, log scale)"``)."""
    if not metric.log_scale:
        return metric.label
    if metric.label.endswith(")"):
        return metric.label[:-1] + ", log scale)"
    return f"{metric.label} (log scale)"


def horizon_panels(
    curves: list[dict],
    names: list[str],
    families: dict[str, str],
    metrics,
    panel_width_in: float = 3.5,
):
    """Per-horizon curves as small panels: one row per group of :func:`row_groups` (the
    paper's method, the other families, the baselines), one column per metric of
    ``metrics`` (y shared down a column), and one legend per row outside the axes. The
    best baseline by mean MSE is a wide light grey reference line in the learned rows. A
    panel whose rows have no value of its metric (all null: it does not apply) says n/a.

    ``curves``: rows of ``model``, ``seconds`` (ahead of the last observed frame) and each
    metric, as ``plots/eval_by_horizon.json``; ``names``: the rows to draw, in order;
    ``panel_width_in``: the width of one panel, inches (narrower for more metrics)."""
    groups = row_groups(names, families)
    styles = row_styles(names, families)
    by_name = {n: [r for r in curves if r["model"] == n] for n in names}
    means = {n: {"mse": _mean([r["mse"] for r in rows])} for n, rows in by_name.items()}
    reference = best_row(means, groups.get("baselines", []))
    from dynocc.metrics import prediction_metrics

    specs = {m.name: m for m in prediction_metrics()}
    metrics = list(metrics)
    figure, axes = plt.subplots(
        len(groups),
        len(metrics),
        figsize=(panel_width_in * len(metrics) + 2.9, 2.5 * len(groups) + 0.5),
        sharex=True,
        sharey="col",
        squeeze=False,
        layout="constrained",
    )
    for r, (group, rows) in enumerate(groups.items()):
        for c, metric in enumerate(metrics):
            axis = axes[r][c]
            if reference is not None and group != "baselines":
                _plot(axis, by_name[reference], metric, color="0.8", linewidth=4, zorder=1)
            drawn = False
            for name in rows:
                style = styles[name]
                drawn |= _plot(
                    axis,
                    by_name[name],
                    metric,
                    color=style.colour,
                    linestyle=style.linestyle,
                    linewidth=1.6,
                    zorder=2,
                )
            if not drawn:  # every value of the group is null: the metric does not apply
                axis.text(
                    0.5,
                    0.5,
                    "n/a for these rows",
                    transform=axis.transAxes,
                    ha="center",
                    va="center",
                    fontsize=9,
                    color="0.4",
                )
            spec = specs.get(metric)
            if spec is not None and spec.log_scale:  # e.g. IS: missing-class penalties (H + W)
                axis.set_yscale("log")
                axis.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
                axis.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
                axis.yaxis.set_minor_formatter(NullFormatter())
            axis.grid(alpha=0.3)
            axis.tick_params(labelsize=8)
            if r == 0:
                axis.set_title(metric if spec is None else metric_title(spec), fontsize=10)
            if r == len(groups) - 1:
                axis.set_xlabel("seconds ahead", fontsize=9)
        axes[r][0].set_ylabel(GROUP_TITLES[group].replace(" (", "\n("), fontsize=9)
        handles = [_handle(styles[n], n) for n in rows]
        if reference is not None and group != "baselines":
            handles.append(
                Line2D([], [], color="0.8", linewidth=4, label=f"best baseline:\n{reference}")
            )
        axes[r][-1].legend(
            handles=handles,
            loc="center left",
            bbox_to_anchor=(1.03, 0.5),
            fontsize=7.5,
            frameon=False,
            handlelength=2.6,
        )
    figure.suptitle(
        "Means over the test windows per step ahead. Colour: the model; line: solid implicit, "
        "dashed ego compensated with constant-velocity poses, dotted with recorded poses\n"
        "(baselines: grey by motion; solid unseen cells unknown, dashed border extended, "
        "dotted vacated footprint filled; dash-dot other road users moved, from the predicted "
        "masks or, dash-dot-dot, the labels)",
        fontsize=8.5,
    )
    return figure


def mse_vs_is(results: dict, families: dict[str, str], panels: dict[str, list[str]]):
    """MSE (x, ×1e-2) against Image Similarity (y, cells), ± one standard error over test
    windows both ways, one marker per row of ``results`` (``mse``, ``mse_se``,
    ``image_similarity``, ``image_similarity_se``; a row without both means is left out).

    ``panels``: title -> rows, one panel each (e.g. the learned rows of one pose setting
    with the baselines that use the same pose information), axes scaled to its rows.
    Learned rows are coloured as :func:`row_styles`, baselines grey; one legend for the
    figure, outside the axes."""
    drawn = {
        title: [
            n
            for n in rows
            if n in results
            and results[n].get("mse") is not None
            and results[n].get("image_similarity") is not None
        ]
        for title, rows in panels.items()
    }
    drawn = {title: rows for title, rows in drawn.items() if rows}
    names = [n for rows in drawn.values() for n in rows]
    styles = row_styles(names, families)
    figure, axes = plt.subplots(1, len(drawn), figsize=(3.9 * len(drawn) + 2.6, 4.4), squeeze=False)
    for axis, (title, rows) in zip(axes[0], drawn.items()):
        shown, away = _in_view(results, rows, styles)
        for name in shown:
            r, style = results[name], styles[name]
            baseline = style.group == "baselines"
            axis.errorbar(
                100 * r["mse"],
                r["image_similarity"],
                xerr=100 * (r.get("mse_se") or 0.0),
                yerr=r.get("image_similarity_se") or 0.0,
                color=style.colour,
                ecolor=style.colour,
                marker=style.marker if baseline else "o",
                markersize=9 if baseline else 5.5,
                markeredgecolor="black" if baseline else "white",
                markeredgewidth=0.7,
                elinewidth=0.8,
                capsize=2,
                alpha=0.8,
                linestyle="none",
                zorder=2 if baseline else 3,
            )
        beyond = [
            f"{n}: MSE {100 * results[n]['mse']:.2f}, IS {results[n]['image_similarity']:.1f}"
            for n in away
        ]
        axis.set_title(title, fontsize=9)
        axis.set_xlabel(
            "\n".join(["MSE ×1e-2", *(["beyond the axes:"] + beyond if beyond else [])]),
            fontsize=9,
        )
        axis.grid(alpha=0.3)
        axis.tick_params(labelsize=8)
    axes[0][0].set_ylabel("Image Similarity (cells)", fontsize=9)
    handles = []
    for name in sorted(names, key=lambda n: styles[n].group == "baselines"):
        style = styles[name]
        label = name if style.group == "baselines" else entry_of(name)
        if label not in [h.get_label() for h in handles]:
            handles.append(
                Line2D(
                    [],
                    [],
                    color=style.colour,
                    marker=style.marker if style.group == "baselines" else "o",
                    markeredgecolor="black" if style.group == "baselines" else "white",
                    linestyle="none",
                    markersize=7,
                    label=label,
                )
            )
    axes[0][-1].legend(
        handles=handles, loc="center left", bbox_to_anchor=(1.03, 0.5), fontsize=7.5, frameon=False
    )
    figure.suptitle(
        "MSE against Image Similarity (lower is better for both), ± one standard error over "
        "test windows",
        fontsize=10,
    )
    figure.tight_layout()
    return figure


def _in_view(results: dict, rows: list[str], styles: dict) -> tuple[list[str], list[str]]:
    """The rows of a panel drawn on its axes, and the baselines left beyond them: a baseline
    further than the learned rows' span (with their standard errors, and at least 10 %% of
    their means) from them on either axis, which would squeeze the learned rows together."""
    learned = [n for n in rows if styles[n].group != "baselines"]
    if not learned:
        return rows, []
    away = []
    for metric in ("mse", "image_similarity"):
        low = min(results[n][metric] - (results[n].get(f"{metric}_se") or 0.0) for n in learned)
        high = max(results[n][metric] + (results[n].get(f"{metric}_se") or 0.0) for n in learned)
        reach = max(high - low, 0.1 * high)
        away += [
            n
            for n in rows
            if n not in learned
            and n not in away
            and not low - reach <= results[n][metric] <= high + reach
        ]
    return [n for n in rows if n not in away], away


def _mean(values) -> float | None:
    finite = [v for v in values if v is not None]
    return sum(finite) / len(finite) if finite else None


def _plot(axis, rows: list[dict], metric: str, **kwargs) -> bool:
    """Draw the non-null points of ``metric``; whether there was one."""
    points = [(r["seconds"], r[metric]) for r in rows if r.get(metric) is not None]
    if points:
        axis.plot(*zip(*points), **kwargs)
    return bool(points)


def _handle(style, label: str) -> Line2D:
    return Line2D([], [], color=style.colour, linestyle=style.linestyle, linewidth=1.6, label=label)
