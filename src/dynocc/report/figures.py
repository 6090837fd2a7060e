"""The figures of ``reports/results.md``; rows are grouped, chosen and drawn as
:mod:`dynocc.viz.rows` says, so that a model looks the same in every figure.

plots/eval_by_horizon.png            MSE, dynamic MSE and Image Similarity per step ahead,
                                     one row of panels per group (the paper's method, the
                                     other families, the baselines)
plots/eval_by_horizon_motion.png     the motion metrics per step ahead (moving soft-IoU,
                                     moving MSE, occupancy PR-AUC, flow EPE), grouped alike
reports/figures/mse_vs_is.png        MSE against Image Similarity with standard errors, one
                                     panel per pose setting with its baselines
reports/figures/qualitative.png      the test window with the most dynamic cells: observed
                                     frames, ground truth, the paper's method, the best other
                                     family and the best baseline, with their error maps
reports/figures/window.gif           the same window over time: ground truth, the paper's
                                     method and the best baseline side by side, the true
                                     moving cells outlined on every panel
"""

from __future__ import annotations

import textwrap
from pathlib import Path

from dynocc import io

PLOT_NAME = "eval_by_horizon.png"
MOTION_PLOT_NAME = "eval_by_horizon_motion.png"
#: The motion metrics of the motion plot, in its column order (those in the curves).
MOTION_PLOT_METRICS = ("moving_soft_iou", "moving_mse", "occupancy_auc", "flow_epe")
SCATTER_NAME = "mse_vs_is.png"
FIGURE_NAME = "qualitative.png"
ANIMATION_NAME = "window.gif"
FRAME_MS = 300  # the animation's frame duration (3x slower than the 10 Hz sensor)
CURVE_KEYS = ("model", "step", "seconds")  # a curve row's other keys are its metrics
HORIZON_STEPS = (1, 5, 10, 15)  # the qualitative figure's steps ahead (0.1 s each)
ROLE_TITLES = {
    "paper": "the paper's method",
    "learned": "best learned row (MSE)",
    "other": "best other family (MSE)",
    "baseline": "best baseline (MSE)",
}


def draw_figures(
    plots_dir: Path,
    figure_dir: Path,
    results: dict,
    curves: list[dict],
    examples: dict,
    observed: int,
    families: dict[str, str] | None = None,
) -> dict[str, Path]:
    """Draw the figures of the module doc and return their paths ``{"curves", "scatter",
    "qualitative", "animation"}``, and ``"motion_curves"`` when the curves hold a metric
    of :data:`MOTION_PLOT_METRICS`.

    ``results``: row -> the ``metrics/eval.json`` entry; ``curves``: the rows of
    ``plots/eval_by_horizon.json``; ``examples``: row or ``"ground truth"`` -> masses of one
    test window (``(T, 2, H, W)`` for the truth, the ``observed`` frames first; ``(T -
    observed, 2, H, W)`` for a row's prediction), and optionally ``"true moving"`` -> the
    window's true moving cells ``(T, H, W)`` bool, outlined in the animation; ``families``:
    learned row -> its predictor family (a row missing from it counts as another family).
    The occupancy curves show the metrics of the ``occupancy`` group, the motion curves
    those of :data:`MOTION_PLOT_METRICS`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dynocc.metrics import prediction_metrics
    from dynocc.report.results import pose_panels
    from dynocc.viz.curves import horizon_panels, mse_vs_is
    from dynocc.viz.rows import chosen_rows

    families = families or {}
    paths = {
        "curves": plots_dir / PLOT_NAME,
        "scatter": figure_dir / SCATTER_NAME,
        "qualitative": figure_dir / FIGURE_NAME,
        "animation": figure_dir / ANIMATION_NAME,
    }
    in_curves = [k for k in (curves[0] if curves else {}) if k not in CURVE_KEYS]
    groups = {m.name: m.group for m in prediction_metrics()}
    occupancy = [k for k in in_curves if groups.get(k, "occupancy") == "occupancy"]
    figure = horizon_panels(curves, list(results), families, occupancy)
    io.save_figure(paths["curves"], figure)
    plt.close(figure)
    motion = [k for k in MOTION_PLOT_METRICS if k in in_curves]
    if motion:
        paths["motion_curves"] = plots_dir / MOTION_PLOT_NAME
        figure = horizon_panels(curves, list(results), families, motion, panel_width_in=3.0)
        io.save_figure(paths["motion_curves"], figure)
        plt.close(figure)
    figure = mse_vs_is(results, families, pose_panels(list(results)))
    io.save_figure(paths["scatter"], figure)
    plt.close(figure)
    shown = {
        role: name for role, name in chosen_rows(results, families).items() if name in examples
    }
    figure = qualitative_figure(examples, shown, observed)
    io.save_figure(paths["qualitative"], figure)
    plt.close(figure)
    write_window_animation(
        paths["animation"],
        examples,
        {r: shown[r] for r in ("paper", "learned", "baseline") if r in shown},
        observed,
        moving=examples.get("true moving"),
    )
    return paths


def row_title(role: str, name: str, width: int = 24) -> str:
    """A row's label in the qualitative figure: its role and its table label
    (:func:`dynocc.report.tables.model_label`), wrapped to ``width`` characters."""
    from dynocc.report.tables import model_label

    label = model_label(name).replace(" (the paper's method)", "")
    return "\n".join([ROLE_TITLES[role] + ":", *textwrap.wrap(label, width)])


def qualitative_figure(examples: dict, shown: dict[str, str], observed: int):
    """The test window of ``examples`` at :data:`HORIZON_STEPS` (those within the window):
    the last observed frames, the ground truth, then each row of ``shown`` (role ->
    row name, roles of :data:`ROLE_TITLES`) in the eOGM colours, and beside each prediction
    its error map ``|p - p_truth|`` (:func:`dynocc.viz.grids.occupancy_error`) on one
    colour bar; at most about 1600 x 1100 pixels at the report's 110 dpi."""
    import matplotlib.pyplot as plt

    from dynocc.viz.grids import ERROR_CMAP, eogm_legend_handles, eogm_rgb, occupancy_error

    truth = examples["ground truth"]
    steps = [s for s in HORIZON_STEPS if s <= truth.shape[0] - observed]
    seen = list(range(max(0, observed - len(steps)), observed))
    rows = list(shown.items())
    n = len(steps)
    figure = plt.figure(figsize=(1.75 + 2.9 * n + 0.9, 1.7 * (2 + len(rows)) + 0.5))
    grid = figure.add_gridspec(
        2 + len(rows),
        2 * n + 1,
        width_ratios=[1] * n + [0.12] + [1] * n,
        left=1.7 / figure.get_figwidth(),
        right=1 - 0.8 / figure.get_figwidth(),
        top=1 - 0.6 / figure.get_figheight(),
        bottom=0.02,
        wspace=0.06,
        hspace=0.3,
    )

    def cell(row: int, column: int, image, title: str | None = None, **kwargs):
        axis = figure.add_subplot(grid[row, column])
        axis.imshow(image, interpolation="nearest", **kwargs)
        axis.set_xticks([])
        axis.set_yticks([])
        if title:
            axis.set_title(title, fontsize=8.5, pad=3)
        return axis

    for c, i in enumerate(seen):
        when = "t" if i == observed - 1 else f"t-{0.1 * (observed - 1 - i):.1f} s"
        axis = cell(0, c, eogm_rgb(truth[i]), f"observed, {when}")
        if c == 0:
            _row_label(axis, "observed")
    for c, s in enumerate(steps):
        axis = cell(1, c, eogm_rgb(truth[observed + s - 1]), f"truth, t+{0.1 * s:.1f} s")
        if c == 0:
            _row_label(axis, "ground truth")
    error_image = None
    for r, (role, name) in enumerate(rows, start=2):
        predicted = examples[name]
        for c, s in enumerate(steps):
            axis = cell(r, c, eogm_rgb(predicted[s - 1]))
            if c == 0:
                _row_label(axis, row_title(role, name))
            error = occupancy_error(predicted[s - 1], truth[observed + s - 1])
            error_axis = cell(
                r,
                n + 1 + c,
                error,
                f"|p - p_truth|, t+{0.1 * s:.1f} s" if r == 2 else None,
                cmap=ERROR_CMAP,
                vmin=0.0,
                vmax=1.0,
            )
            error_image = error_axis.images[0]
    legend_axis = figure.add_subplot(grid[0:2, n + 1 :])
    legend_axis.set_axis_off()
    legend_axis.legend(
        handles=eogm_legend_handles(),
        title="eOGM colours",
        loc="upper left",
        bbox_to_anchor=(0.05, 0.8),
        fontsize=9,
        title_fontsize=9,
        frameon=False,
    )
    legend_axis.text(
        0.05,
        0.3,
        "error maps: |p - p_truth| of the occupancy\nprobability p = 0.5 m(O) + 0.5 (1 - m(F)),\n"
        "white where the prediction is right, dark where it is wrong",
        transform=legend_axis.transAxes,
        va="center",
        fontsize=8.5,
    )
    if error_image is not None:
        bar_axis = figure.add_axes(
            (
                1 - 0.68 / figure.get_figwidth(),
                0.02,
                0.14 / figure.get_figwidth(),
                len(rows) / (2 + len(rows)) * (1 - 0.6 / figure.get_figheight()) - 0.03,
            )
        )
        bar = figure.colorbar(error_image, cax=bar_axis)
        bar.set_label("|p - p_truth|", fontsize=8.5)
        bar.ax.tick_params(labelsize=8)
    figure.suptitle(
        "The test window with the most dynamic cells: predictions and their errors",
        fontsize=11,
        y=1 - 0.15 / figure.get_figheight(),
    )
    return figure


def _row_label(axis, text: str) -> None:
    """A row's label left of its first panel, horizontal (never clipped: the figure's left
    margin is wide enough for :func:`row_title`)."""
    axis.set_ylabel(text, fontsize=8, rotation=0, ha="right", va="center", labelpad=6)


def write_window_animation(
    path: Path, examples: dict, shown: dict[str, str], observed: int, moving=None
) -> None:
    """An animated GIF of one test window in the eOGM colours (red occupied, blue free,
    green unknown, with a legend): the ground truth and each row of ``shown`` (role of
    :data:`ROLE_TITLES` -> row name) side by side. The ``observed`` frames are shown in
    every panel (the inputs), then each panel's own frames of the predicted steps, titled
    with their time. ``moving``: the window's true moving cells ``(T, H, W)`` bool; their
    outline (:func:`dynocc.viz.grids.outline_rgb`) is drawn on every panel of each frame,
    so a prediction is seen against where the movers truly are."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Patch

    from dynocc.viz.grids import OUTLINE_COLOUR, eogm_legend_handles, eogm_rgb, outline_rgb

    def frame_rgb(grid, frame: int):
        rgb = eogm_rgb(grid)
        return rgb if moving is None else outline_rgb(rgb, moving[frame])

    truth = examples["ground truth"]
    panels = [("ground truth", None)] + [
        (f"{ROLE_TITLES[role]}\n{name}", name) for role, name in shown.items()
    ]
    figure, axes = plt.subplots(1, len(panels), figsize=(2.8 * len(panels), 3.5), squeeze=False)
    images = []
    for axis, (label, _) in zip(axes[0], panels):
        axis.set_xticks([])
        axis.set_yticks([])
        axis.set_title(label, fontsize=8)
        images.append(axis.imshow(frame_rgb(truth[0], 0), interpolation="nearest"))
    title = figure.suptitle("", fontsize=10)
    handles = eogm_legend_handles()
    if moving is not None:
        handles.append(
            Patch(facecolor="0.3", edgecolor=OUTLINE_COLOUR, label="truly moving (outline)")
        )
    figure.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    figure.tight_layout(rect=(0, 0.08, 1, 0.9))

    def draw(frame: int) -> list:
        ahead = frame - (observed - 1)
        for image, (_, name) in zip(images, panels):
            if frame < observed or name is None:
                grid = truth[frame]
            else:
                grid = examples[name][frame - observed]
            image.set_data(frame_rgb(grid, frame))
        title.set_text(
            f"observed, t{0.1 * ahead:+.1f} s"
            if frame < observed
            else f"predicted, t+{0.1 * ahead:.1f} s"
        )
        return [*images, title]

    animation = FuncAnimation(figure, draw, frames=truth.shape[0], blit=False)
    with io.atomic_path(path, suffix=".gif") as tmp:
        animation.save(tmp, writer=PillowWriter(fps=1000 / FRAME_MS), dpi=90)
    plt.close(figure)


__all__ = ["draw_figures", "qualitative_figure", "row_title", "write_window_animation"]
