"""The Markdown tables of ``reports/results.md``: the models' table, the motion table, the
paper's, segmentation.

:data:`LABELS` names each model of ``evaluate.models`` / ``evaluate.baselines`` in the
tables (:func:`model_label`, which also names the ``_ego`` / ``_ego_planned`` rows);
:data:`PAPER` is the paper's table, shown beside the measured one. The models' table has a
column per prediction metric of the ``occupancy`` group
(:func:`dynocc.metrics.prediction_metrics`); the motion table (:func:`motion_table`) the
moving soft-IoU at :data:`MOTION_SECONDS` and the means of the other motion metrics.
"""

from __future__ import annotations

import json
from pathlib import Path

LABELS = {
    "double_prong_predicted": "double prong + predicted masks (the paper's method)",
    "double_prong_gt": "double prong + ground-truth masks (upper bound)",
    "double_prong_none": "double prong, no masks (all static)",
    "prednet": "PredNet",
    "predrnnpp": "PredRNN++",
    "mim": "MIM",
    "double_prong_flow": "double prong with explicit motion + predicted masks",
    "double_prong_flow_gt": "double prong with explicit motion + ground-truth masks",
    "double_prong_flow_none": "double prong with explicit motion, no masks (every occupied cell may move)",
    "last_frame": "last frame (no motion)",
    "constant_velocity_last_frame": "last frame moved by the extrapolated ego motion (constant velocity)",
    "ego_compensated_last_frame": "last frame moved by the recorded future ego motion",
    "constant_velocity_last_frame_border": "last frame moved by the extrapolated ego motion, border extended",
    "ego_compensated_last_frame_border": "last frame moved by the recorded future ego motion, border extended",
    "constant_velocity_last_frame_border_vacated": "last frame moved by the extrapolated ego motion, border extended, vacated footprint at its training mean",
    "ego_compensated_last_frame_border_vacated": "last frame moved by the recorded future ego motion, border extended, vacated footprint at its training mean",
    "constant_velocity_objects": "objects of the predicted masks moved at constant velocity, the rest as the vacated constant-velocity baseline",
    "constant_velocity_objects_registered": "objects of the predicted masks moved at their registered velocity, the rest as the vacated constant-velocity baseline",
    "constant_velocity_objects_labelled": "labelled objects moved at their velocity (perfect perception), the rest as the vacated constant-velocity baseline",
}

# Suffixes of the compensated models' rows (``predictors.<name>.ego_motion: compensated``).
EGO_SUFFIXES = {
    "_ego_planned": "ego motion compensated, recorded future poses",
    "_ego": "ego motion compensated, constant-velocity future poses",
}


def model_label(name: str) -> str:
    """The table label of a model or baseline: :data:`LABELS`, with the ego-motion setting
    of a compensated model's row (``<entry>_ego`` / ``<entry>_ego_planned``) appended."""
    if name in LABELS:
        return LABELS[name]
    for suffix, setting in EGO_SUFFIXES.items():
        if name.endswith(suffix) and name.removesuffix(suffix) in LABELS:
            return f"{LABELS[name.removesuffix(suffix)]}; {setting}"
    return name


# The paper's Table (Waymo, averaged over the 15-step horizon): params (M), MSE x1e-2,
# dynamic MSE x1e-3, Image Similarity; see ``docs/method.md``, "Metrics".
PAPER = {
    "mim": (6.8, 3.41, 2.23, 6.86),
    "predrnnpp": (1.8, 3.45, 2.38, 7.08),
    "prednet": (1.2, 3.50, 2.53, 7.58),
    "double_prong_predicted": ("6.7 + 1.8", 3.19, 2.24, 5.97),
    "double_prong_gt": (1.8, 3.17, 2.03, 5.86),
}


def _optional(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def _cell(value: float | None, se: float | None, scale: float, digits: int, best: bool) -> str:
    if value is None:
        return "n/a"
    text = f"{value * scale:.{digits}f}"
    if se is not None:
        text += f" ± {se * scale:.{digits}f}"
    return f"**{text}**" if best else text


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def prediction_table(results: dict, metrics=None) -> str:
    """The paper-style Markdown table: models as rows, one column per prediction metric
    (``metrics``: :class:`dynocc.metrics.PredictionMetric` instances; default every
    registered one, :func:`dynocc.metrics.prediction_metrics`), each shown as
    ``value * scale`` ± its standard error with the metric's digits, the best of each
    column (by ``higher_is_better``) in bold."""
    from dynocc.metrics import prediction_metrics

    metrics = prediction_metrics() if metrics is None else tuple(metrics)
    best = {}
    for metric in metrics:
        values = [r.get(metric.name) for r in results.values()]
        values = [v for v in values if v is not None]
        pick = max if metric.higher_is_better else min
        best[metric.name] = pick(values, default=None)
    headings = [m.table_label for m in metrics]
    lines = [
        f"| model | params (M) | {' | '.join(headings)} | latency (ms) |",
        "|---|---|" + "---|" * len(metrics) + "---|",
    ]
    for name, r in results.items():
        cells = []
        for metric in metrics:
            value = r.get(metric.name)
            is_best = value is not None and value == best[metric.name]
            se = r.get(f"{metric.name}_se")
            cells.append(_cell(value, se, metric.scale, metric.digits, is_best))
        params = f"{r['params_m']:.3f}" if r["params_m"] else "0"
        lines.append(
            f"| {model_label(name)} | {params} | {' | '.join(cells)} | {r['latency_ms']:.1f} |"
        )
    return "\n".join(lines)


#: The steps ahead (seconds) of the motion table's moving soft-IoU columns.
MOTION_SECONDS = (0.5, 1.0, 1.5)
#: The motion table's columns after the moving soft-IoU: means over the horizon.
MOTION_MEANS = ("moving_mse", "occupancy_auc", "flow_epe")
#: The baselines that forecast a motion of other road users (and so a flow).
MOTION_FORECASTS = (
    "constant_velocity_objects",
    "constant_velocity_objects_registered",
    "constant_velocity_objects_labelled",
)


def _at_seconds(curves: list[dict], name: str, metric: str, seconds: float) -> float | None:
    """``metric`` of row ``name`` at ``seconds`` ahead in the per-horizon ``curves`` (None
    when the windows do not reach so far or the value is null)."""
    return next(
        (
            r.get(metric)
            for r in curves
            if r["model"] == name and abs(r["seconds"] - seconds) < 1e-6
        ),
        None,
    )


def motion_table(
    results: dict,
    curves: list[dict] | None = None,
    motion_labels: bool = True,
    source: str = "",
    skipped: tuple[str, ...] | list[str] = (),
) -> str:
    """The motion table: one line per row of ``results``, the moving soft-IoU at
    :data:`MOTION_SECONDS` ahead (from the per-horizon ``curves``, the rows of
    ``plots/eval_by_horizon.json``), then the means of :data:`MOTION_MEANS` (moving MSE,
    occupancy PR-AUC, flow EPE) with their standard errors; the best of a column in bold
    (by the metric's ``higher_is_better``), null shown as ``n/a``. Below it, one line for
    each reason a cell is n/a: steps beyond the windows' horizon, rows that forecast no
    motion, a store without motion labels (``motion_labels`` False; ``source`` names the
    data source, ``skipped`` the baselines that were not run for it), steps or rows where
    no test window has a moving cell."""
    from dynocc.metrics import prediction_metrics

    curves = curves or []
    specs = {m.name: m for m in prediction_metrics()}
    iou = specs["moving_soft_iou"]
    columns = [(f"moving soft-IoU {s:.1f} s", iou, s) for s in MOTION_SECONDS]
    columns += [(specs[m].table_label, specs[m], None) for m in MOTION_MEANS]
    values = {
        name: [
            _at_seconds(curves, name, metric.name, s) if s is not None else r.get(metric.name)
            for _, metric, s in columns
        ]
        for name, r in results.items()
    }
    best = []
    for c, (_, metric, _) in enumerate(columns):
        found = [v[c] for v in values.values() if v[c] is not None]
        best.append((max if metric.higher_is_better else min)(found, default=None))
    lines = [
        "| model | " + " | ".join(title for title, *_ in columns) + " |",
        "|---|" + "---|" * len(columns),
    ]
    for name, r in results.items():
        cells = []
        for c, (_, metric, seconds) in enumerate(columns):
            value = values[name][c]
            se = None if seconds is not None else r.get(f"{metric.name}_se")
            cells.append(
                _cell(
                    value, se, metric.scale, metric.digits, value is not None and value == best[c]
                )
            )
        lines.append(f"| {model_label(name)} | " + " | ".join(cells) + " |")
    return "\n".join(
        [*lines, "", *motion_na_lines(results, curves, motion_labels, source, skipped)]
    )


def motion_na_lines(
    results: dict,
    curves: list[dict],
    motion_labels: bool = True,
    source: str = "",
    skipped: tuple[str, ...] | list[str] = (),
) -> list[str]:
    """One line per reason a cell of :func:`motion_table` is n/a (none when none is)."""
    horizon = max((r["seconds"] for r in curves), default=0.0)
    beyond = [s for s in MOTION_SECONDS if s > horizon + 1e-6]
    lines = []
    if beyond:
        steps = len({r["step"] for r in curves})
        lines.append(
            f"The moving soft-IoU at {', '.join(f'{s:.1f}' for s in beyond)} s is n/a: the "
            f"windows predict {steps} steps ({horizon:.1f} s)."
        )
    if not motion_labels:
        not_run = f" and {', '.join(f'`{b}`' for b in skipped)} was not run" if skipped else ""
        lines.append(
            f"No motion labels: `{source}` has no labelled boxes, so flow EPE is n/a for "
            f"every row{not_run}."
        )
    else:
        no_flow = [
            n for n, r in results.items() if r.get("flow_epe") is None and n not in MOTION_FORECASTS
        ]
        forecasts = [n for n in results if n not in no_flow]
        if no_flow:
            lines.append(
                f"Flow EPE is n/a for the rows that forecast no motion of other road users "
                f"({len(no_flow)} of {len(results)}"
                + (f": all but {', '.join(f'`{n}`' for n in forecasts)}" if forecasts else "")
                + "); they give no flow to compare with the labelled flow."
            )
    shown = {round(s, 6) for s in MOTION_SECONDS if s not in beyond}
    empty = [
        n
        for n, r in results.items()
        if any(r.get(m) is None for m in ("moving_mse", "occupancy_auc"))
        or (motion_labels and n in MOTION_FORECASTS and r.get("flow_epe") is None)
        or any(
            row.get("moving_soft_iou") is None
            for row in curves
            if row["model"] == n and round(row["seconds"], 6) in shown
        )
    ]
    if empty:
        lines.append(
            "Elsewhere n/a: no test window has a moving cell (truly moving or left behind) at "
            "that step, a truly moving labelled cell (flow EPE) or an occupied cell that the "
            "target frame observed (AUC), so the metric is undefined there ("
            + ("every row" if len(empty) == len(results) else ", ".join(f"`{n}`" for n in empty))
            + ")."
        )
    return lines


def paper_table() -> str:
    lines = ["| model | params (M) | MSE ×1e-2 | dynamic MSE ×1e-3 | IS |", "|---|---|---|---|---|"]
    for name, (params, mse, dyn, image_similarity) in PAPER.items():
        lines.append(
            f"| {LABELS[name]} | {params} | {mse:.2f} | {dyn:.2f} | {image_similarity:.2f} |"
        )
    return "\n".join(lines)


def segmentation_section(metrics_dir: Path) -> str:
    """The segmentation tables from the segmenter, masks and ablation metrics files in
    ``metrics_dir``."""
    seg = _read_json(metrics_dir / "segmenter.json")
    masks = _read_json(metrics_dir / "masks.json")
    ablation = _read_json(metrics_dir / "segmenter_ablation.json")
    out = []
    if seg:
        keys = ("iou_dynamic", "iou_static", "iou_mean", "precision_dynamic", "recall_dynamic")
        out += [
            "| segmenter (test split, occupied cells) | " + " | ".join(keys) + " |",
            "|---|" + "---|" * len(keys),
        ]
        threshold = seg.get("decision_threshold", 0.5)
        out.append(
            f"| SalsaNext{'' if threshold == 0.5 else f' (threshold {threshold})'} | "
            + " | ".join(f"{seg[k]:.3f}" for k in keys)
            + " |"
        )
        if seg.get("argmax") and threshold != 0.5:
            out.append(
                "| SalsaNext, argmax | "
                + " | ".join(f"{seg['argmax'][k]:.3f}" for k in keys)
                + " |"
            )
        if seg.get("rgm_threshold"):
            out.append(
                "| RGM threshold (no learning) | "
                + " | ".join(f"{seg['rgm_threshold'][k]:.3f}" for k in keys)
                + " |"
            )
        out.append("\nThe paper (Waymo): dynamic IoU 0.545, static 0.995, mean 0.770.\n")
    if masks:
        out += [
            "| predicted masks (every frame) | dynamic IoU | precision | recall |",
            "|---|---|---|---|",
        ]
        out += [
            f"| {split} | {m['iou_dynamic']:.3f} | {m['precision_dynamic']:.3f} | {m['recall_dynamic']:.3f} |"
            for split, m in masks.items()
        ]
        out.append("")
    if ablation:
        out += [
            "| RGM offsets (equal, smaller budget) | dynamic IoU | mean IoU | "
            "RGM-threshold dynamic IoU (the same test frames) |",
            "|---|---|---|---|",
        ]
        out += [
            f"| {v} {m['rgm_offsets']} | {m['iou_dynamic']:.3f} | {m['iou_mean']:.3f} | "
            f"{_optional(m.get('rgm_threshold_iou_dynamic'))} |"
            for v, m in ablation.items()
        ]
    return "\n".join(out) if out else "(no segmentation metrics found)"
