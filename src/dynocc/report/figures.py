"""The figures of ``reports/results.md``: the per-horizon curves and the qualitative grid.

plots/eval_by_horizon.png            MSE, dynamic MSE and Image Similarity per step ahead
reports/figures/qualitative.png      the test window with the most dynamic cells
"""

from __future__ import annotations

from pathlib import Path

from dynocc import io
from dynocc.metrics import METRIC_NAMES
from dynocc.metrics.baselines import BASELINE_KINDS

PLOT_NAME = "eval_by_horizon.png"
FIGURE_NAME = "qualitative.png"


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
    ``{"curves": path, "qualitative": path}``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dynocc.viz.grids import eogm_rgb, grid_table

    paths = {
        "curves": plots_dir / PLOT_NAME,
        "qualitative": figure_dir / FIGURE_NAME,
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
    return paths
