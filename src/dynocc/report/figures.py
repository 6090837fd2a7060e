"""The figures of ``reports/results.md``: the per-horizon curves, the qualitative grid and
the animated test window.

plots/eval_by_horizon.png            MSE, dynamic MSE and Image Similarity per step ahead
reports/figures/qualitative.png      the test window with the most dynamic cells
reports/figures/window.gif           the same window over time: ground truth, the best
                                     learned model and the best baseline side by side
"""

from __future__ import annotations

from pathlib import Path

from dynocc import io
from dynocc.metrics import METRIC_NAMES
from dynocc.metrics.baselines import BASELINE_KINDS

PLOT_NAME = "eval_by_horizon.png"
FIGURE_NAME = "qualitative.png"
ANIMATION_NAME = "window.gif"
FRAME_MS = 300  # the animation's frame duration (3x slower than the 10 Hz sensor)


def draw_figures(
    plots_dir: Path,
    figure_dir: Path,
    results: dict,
    curves: list[dict],
    examples: dict,
    observed: int,
) -> dict[str, Path]:
    """Draw the curves (``curves``: rows of model, step, seconds and each metric) as
    ``plots_dir/eval_by_horizon.png`` and the qualitative figure (``examples``: model or
    ``"ground truth"`` -> frames) as ``figure_dir/qualitative.png``; returns
    ``{"curves": path, "qualitative": path, "animation": path}``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dynocc.viz.grids import eogm_rgb, grid_table

    paths = {
        "curves": plots_dir / PLOT_NAME,
        "qualitative": figure_dir / FIGURE_NAME,
        "animation": figure_dir / ANIMATION_NAME,
    }
    figure, axes = plt.subplots(1, 3, figsize=(15, 4))
    titles = {
        "mse": "MSE",
        "dynamic_mse": "dynamic MSE",
        "image_similarity": "Image Similarity (cells)",
    }
    for axis, metric in zip(axes, METRIC_NAMES):
        for name in results:
            rows = [r for r in curves if r["model"] == name]
            style = "--" if name in BASELINE_KINDS else "-"
            axis.plot([r["seconds"] for r in rows], [r[metric] for r in rows], style, label=name)
        axis.set_xlabel("seconds ahead")
        axis.set_title(titles[metric])
        if metric == "image_similarity":
            axis.set_yscale("log")  # missing-class penalties (H + W) dwarf the rest
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    figure.tight_layout()
    io.save_figure(paths["curves"], figure)
    plt.close(figure)

    truth = examples["ground truth"]
    horizons = [s for s in (1, 5, 10, 15) if s <= truth.shape[0] - observed]
    titles_q = [f"+{0.1 * s:.1f} s" for s in horizons]
    # The last observed frames, each titled with its own time (t = the last observed frame).
    seen = list(range(observed - len(horizons), observed))
    rows = [
        (
            "observed",
            [eogm_rgb(truth[i]) for i in seen],
            [f"t-{0.1 * (observed - 1 - i):.1f} s" if i < observed - 1 else "t" for i in seen],
        ),
        ("ground truth", [eogm_rgb(truth[observed + s - 1]) for s in horizons]),
    ]
    rows += [(name, [eogm_rgb(examples[name][s - 1]) for s in horizons]) for name in results]
    figure = grid_table(
        rows,
        titles_q,
        title="test window with the most dynamic cells (red occupied, blue free, green unknown)",
    )
    io.save_figure(paths["qualitative"], figure)
    plt.close(figure)
    write_window_animation(paths["animation"], results, examples, observed)
    return paths


def _best(results: dict, names: list[str]) -> str | None:
    scored = [n for n in names if results[n].get("mse") is not None]
    return min(scored, key=lambda n: results[n]["mse"]) if scored else None


def write_window_animation(path: Path, results: dict, examples: dict, observed: int) -> None:
    """An animated GIF of one test window in the paper's colours (red occupied, blue free,
    green unknown): the ground truth, the learned model and the baseline with the lowest
    MSE side by side. The ``observed`` frames are shown in every panel (the inputs), then
    each panel's own frames of the 15 predicted steps, titled with their time."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    from dynocc.viz.grids import eogm_rgb

    truth = examples["ground truth"]
    learned = _best(results, [n for n in results if n not in BASELINE_KINDS and n in examples])
    baseline = _best(results, [n for n in results if n in BASELINE_KINDS and n in examples])
    panels = [("ground truth", None)] + [(n, n) for n in (learned, baseline) if n is not None]
    figure, axes = plt.subplots(1, len(panels), figsize=(2.8 * len(panels), 3.2), squeeze=False)
    images = []
    for axis, (label, _) in zip(axes[0], panels):
        axis.set_xticks([])
        axis.set_yticks([])
        axis.set_title(label, fontsize=9)
        images.append(axis.imshow(eogm_rgb(truth[0]), interpolation="nearest"))
    title = figure.suptitle("", fontsize=10)
    figure.tight_layout(rect=(0, 0, 1, 0.9))

    def draw(frame: int) -> list:
        ahead = frame - (observed - 1)
        for image, (_, name) in zip(images, panels):
            if frame < observed or name is None:
                grid = truth[frame]
            else:
                grid = examples[name][frame - observed]
            image.set_data(eogm_rgb(grid))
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
