"""The ``evaluate`` stage: every trained predictor and the trivial baselines on the test split.

Runs each model of ``evaluate.models`` (``<checkpoint_root>/<name>/mode2.ckpt``) and each
baseline of ``evaluate.baselines`` through ``Trainer.test`` on the non-overlapping test
windows (``predictor.window`` frames, ``predictor.observed`` observed), with
:class:`dynocc.metrics.OccupancyPredictionMetrics`. A double prong is fed the mask source
it was trained with (recorded in its checkpoint). Writes:

    metrics/eval.json              model -> params_m, mse, mse_se, dynamic_mse,
                                   dynamic_mse_se, image_similarity, image_similarity_se,
                                   latency_ms, test_windows
    plots/eval_by_horizon.json     rows: model, step, seconds, mse, dynamic_mse,
                                   image_similarity
    plots/eval_by_horizon/<metric>.json   the same per metric, one column per model (DVC plots)
    plots/eval_by_horizon.png      the curves
    reports/results.md             the paper-style table beside the paper's, segmentation
                                   IoU, the RGM ablation, curves and qualitative figures
    reports/figures/*.png          the figures the report shows

``latency_ms``: mean wall time of one 15-step prediction of one window (batch 1,
``torch.inference_mode``, ``trainer.num_threads`` threads, this machine) over
``evaluate.latency_repeats`` runs after one warm-up. Standard errors are over test windows
(null when there is a single window). Everything is logged to one MLflow run.
"""

from __future__ import annotations

import json
import logging
import math
import platform
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig

from dynocc import io
from dynocc.config import validate_config
from dynocc.errors import ConfigError
from dynocc.lit.predictor import (
    OccupancyForecaster,
    PredictorDataModule,
    PredictorModule,
    TrivialForecaster,
)
from dynocc.metrics import METRIC_NAMES, horizon_seconds
from dynocc.stages import make_trainer, tracked_run
from dynocc.tracking import SweepContext

log = logging.getLogger(__name__)

METRICS_PATH = Path("metrics/eval.json")
PLOT_DATA_PATH = Path("plots/eval_by_horizon.json")
PLOT_WIDE_DIR = Path("plots/eval_by_horizon")
PLOT_PATH = Path("plots/eval_by_horizon.png")
FIGURE_DIR = Path("reports/figures")

LABELS = {
    "double_prong_predicted": "double prong + predicted masks (the paper's method)",
    "double_prong_gt": "double prong + ground-truth masks (upper bound)",
    "double_prong_none": "double prong, no masks (all static)",
    "prednet": "PredNet",
    "predrnnpp": "PredRNN++",
    "mim": "MIM",
    "last_frame": "last frame (no motion)",
    "ego_compensated_last_frame": "last frame moved by the ego motion",
}

# The paper's Table (Waymo, averaged over the 15-step horizon): params (M), MSE x1e-2,
# dynamic MSE x1e-3, Image Similarity; see shared/reference/method.md.
PAPER = {
    "mim": (6.8, 3.41, 2.23, 6.86),
    "predrnnpp": (1.8, 3.45, 2.38, 7.08),
    "prednet": (1.2, 3.50, 2.53, 7.58),
    "double_prong_predicted": ("6.7 + 1.8", 3.19, 2.24, 5.97),
    "double_prong_gt": (1.8, 3.17, 2.03, 5.86),
}


def _datamodule(cfg: DictConfig, mask_source: str) -> PredictorDataModule:
    pred, ev = cfg.predictor, cfg.evaluate
    return PredictorDataModule(
        ev.store_dir,
        window=pred.window,
        batch_size=ev.batch_size,
        mask_source=mask_source,
        masks_dir=ev.masks_dir,
        require_dynamic=False,
        max_eval_windows=ev.max_test_windows,
        seed=cfg.seed,
    )


def _load_model(cfg: DictConfig, name: str) -> tuple[PredictorModule, str]:
    checkpoint = Path(cfg.evaluate.checkpoint_root) / name / "mode2.ckpt"
    if not checkpoint.exists():
        raise ConfigError(f"evaluate.models lists {name!r} but {checkpoint} does not exist: run train_predictor first")
    module = PredictorModule.load_from_checkpoint(checkpoint, map_location="cpu", weights_only=False)
    if int(module.hparams.observed) != cfg.predictor.observed:
        raise ConfigError(
            f"{checkpoint} observes {module.hparams.observed} frames, predictor.observed is {cfg.predictor.observed}"
        )
    return module, module.hparams.get("mask_source") or "gt"


def _latency_ms(module: OccupancyForecaster, batch: dict, repeats: int) -> float:
    module.eval()
    with torch.inference_mode():
        module.predict_future(batch)  # warm-up
        started = time.perf_counter()
        for _ in range(repeats):
            module.predict_future(batch)
    return (time.perf_counter() - started) * 1e3 / repeats


def _first_item(datamodule: PredictorDataModule, index: int = 0) -> dict:
    item = datamodule.dataset("test")[index]
    return {k: (v[None] if torch.is_tensor(v) else [v]) for k, v in item.items()}


def _finite(value: float) -> float | None:
    return None if value is None or not math.isfinite(float(value)) else float(value)


def _summary_row(module: OccupancyForecaster, params: int, latency: float) -> dict:
    s = module.test_summary
    row = {"params_m": round(params / 1e6, 4)}
    for name in METRIC_NAMES:
        row[name] = _finite(round(float(s[name]), 7))
        row[f"{name}_se"] = _finite(round(float(s[f"{name}_se"]), 7))
    row["latency_ms"] = round(latency, 2)
    row["test_windows"] = int(s["num_sequences"])
    return row


def _most_dynamic_window(datamodule: PredictorDataModule, observed: int) -> int:
    dataset = datamodule.dataset("test")
    counts = [float(dataset[i]["true_mask"][observed:].sum()) for i in range(len(dataset))]
    return int(np.argmax(counts))


def run(cfg: DictConfig | dict, sweep: SweepContext | None = None, output_dir: Path = Path(".")) -> dict:
    cfg = validate_config(cfg)
    ev, pred = cfg.evaluate, cfg.predictor
    torch.manual_seed(cfg.seed)
    observed = pred.observed
    steps = pred.window - observed
    seconds = horizon_seconds(steps).tolist()
    results: dict[str, dict] = {}
    curves: list[dict] = []
    examples: dict[str, np.ndarray] = {}
    trainer = make_trainer(cfg, 1, False, [], enable_progress_bar=False)

    datamodules: dict[str, PredictorDataModule] = {}

    def datamodule_for(mask_source: str) -> PredictorDataModule:
        if mask_source not in datamodules:
            datamodules[mask_source] = _datamodule(cfg, mask_source)
            if len(datamodules[mask_source].dataset("test")) == 0:
                raise ConfigError(f"no test windows of {pred.window} frames in {ev.store_dir}")
        return datamodules[mask_source]

    reference = datamodule_for("gt")
    example_index = _most_dynamic_window(reference, observed)
    example = _first_item(reference, example_index)
    examples["ground truth"] = example["masses"][0].numpy()

    entries: list[tuple[str, OccupancyForecaster, str, int]] = []
    for name in ev.models:
        module, mask_source = _load_model(cfg, name)
        entries.append((name, module, mask_source, sum(p.numel() for p in module.model.parameters())))
    for name in ev.baselines:
        module = TrivialForecaster(
            name, observed=observed, resolution_m=cfg.grid.resolution_m,
            ego_x_m=tuple(cfg.grid.ego_footprint_x_m), ego_y_m=tuple(cfg.grid.ego_footprint_y_m),
        )
        entries.append((name, module, "gt", 0))

    with tracked_run(cfg, "evaluate", sweep=sweep, params={"models": list(ev.models), "baselines": list(ev.baselines),
                                                            "window": pred.window, "observed": observed}) as tracker:
        for name, module, mask_source, params in entries:
            datamodule = datamodule_for(mask_source)
            trainer.test(module, datamodule=datamodule, verbose=False)
            latency = _latency_ms(module, _first_item(datamodule), ev.latency_repeats)
            results[name] = _summary_row(module, params, latency)
            summary = module.test_summary
            for step in range(steps):
                curves.append({
                    "model": name, "step": step + 1, "seconds": round(seconds[step], 2),
                    **{m: _finite(round(float(summary[f"{m}_per_step"][step]), 7)) for m in METRIC_NAMES},
                })
            with torch.inference_mode():
                examples[name] = module.predict_future(_first_item(datamodule, example_index))[0].numpy()
            log.info("evaluate %s: %s", name, results[name])
            tracker.log_metrics({f"{name}.{k}": v for k, v in results[name].items() if v is not None})

        io.write_json(output_dir / METRICS_PATH, results)
        io.write_json(output_dir / PLOT_DATA_PATH, curves)
        for metric in METRIC_NAMES:
            wide = [
                {"step": s + 1, "seconds": round(seconds[s], 2),
                 **{r["model"]: r[metric] for r in curves if r["step"] == s + 1}}
                for s in range(steps)
            ]
            io.write_json(output_dir / PLOT_WIDE_DIR / f"{metric}.json", wide)
        figures = _figures(output_dir, results, curves, examples, observed)
        report = output_dir / ev.report_path
        io.write_text(report, render_report(cfg, results, figures, report.parent, output_dir))
        for path in (output_dir / METRICS_PATH, output_dir / PLOT_DATA_PATH, report):
            tracker.log_artifact(path)
        for path in figures.values():
            tracker.log_artifact(path, "figures")
    return results


# ----------------------------------------------------------------------------- figures


def _figures(output_dir: Path, results: dict, curves: list[dict], examples: dict, observed: int) -> dict[str, Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dynocc.viz.grids import eogm_rgb, grid_table

    paths = {"curves": output_dir / PLOT_PATH, "qualitative": output_dir / FIGURE_DIR / "qualitative.png"}
    figure, axes = plt.subplots(1, 3, figsize=(15, 4))
    titles = {"mse": "MSE", "dynamic_mse": "dynamic MSE", "image_similarity": "Image Similarity (cells)"}
    for axis, metric in zip(axes, METRIC_NAMES):
        for name in results:
            rows = [r for r in curves if r["model"] == name]
            style = "--" if name in TrivialForecaster.KINDS else "-"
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
    rows = [
        (f"observed t-{0.1 * (len(horizons) - 1):.1f} .. t",
         [eogm_rgb(truth[observed - len(horizons) + i]) for i in range(len(horizons))]),
        ("ground truth", [eogm_rgb(truth[observed + s - 1]) for s in horizons]),
    ]
    rows += [(name, [eogm_rgb(examples[name][s - 1]) for s in horizons]) for name in results]
    figure = grid_table(rows, titles_q, title="test window with the most dynamic cells (red occupied, blue free, green unknown)")
    io.save_figure(paths["qualitative"], figure)
    plt.close(figure)
    return paths


# ----------------------------------------------------------------------------- report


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


def prediction_table(results: dict) -> str:
    """The paper-style Markdown table: models as rows, the best of each column in bold."""
    columns = (("mse", 1e2, 3), ("dynamic_mse", 1e3, 3), ("image_similarity", 1.0, 2))
    best = {m: min((r[m] for r in results.values() if r[m] is not None), default=None) for m, _, _ in columns}
    lines = [
        "| model | params (M) | MSE ×1e-2 | dynamic MSE ×1e-3 | IS (cells) | latency (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        cells = [_cell(r[m], r[f"{m}_se"], s, d, r[m] is not None and r[m] == best[m]) for m, s, d in columns]
        params = f"{r['params_m']:.3f}" if r["params_m"] else "0"
        lines.append(f"| {LABELS.get(name, name)} | {params} | {' | '.join(cells)} | {r['latency_ms']:.1f} |")
    return "\n".join(lines)


def paper_table() -> str:
    lines = ["| model | params (M) | MSE ×1e-2 | dynamic MSE ×1e-3 | IS |", "|---|---|---|---|---|"]
    for name, (params, mse, dyn, image_similarity) in PAPER.items():
        lines.append(f"| {LABELS[name]} | {params} | {mse:.2f} | {dyn:.2f} | {image_similarity:.2f} |")
    return "\n".join(lines)


def segmentation_section(root: Path) -> str:
    seg = _read_json(root / "metrics/segmenter.json")
    masks = _read_json(root / "metrics/masks.json")
    ablation = _read_json(root / "metrics/segmenter_ablation.json")
    out = []
    if seg:
        keys = ("iou_dynamic", "iou_static", "iou_mean", "precision_dynamic", "recall_dynamic")
        out += ["| segmenter (test split, occupied cells) | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
        threshold = seg.get("decision_threshold", 0.5)
        out.append(f"| SalsaNext{'' if threshold == 0.5 else f' (threshold {threshold})'} | "
                   + " | ".join(f"{seg[k]:.3f}" for k in keys) + " |")
        if seg.get("argmax") and threshold != 0.5:
            out.append("| SalsaNext, argmax | " + " | ".join(f"{seg['argmax'][k]:.3f}" for k in keys) + " |")
        if seg.get("rgm_threshold"):
            out.append("| RGM threshold (no learning) | "
                       + " | ".join(f"{seg['rgm_threshold'][k]:.3f}" for k in keys) + " |")
        out.append("\nThe paper (Waymo): dynamic IoU 0.545, static 0.995, mean 0.770.\n")
    if masks:
        out += ["| predicted masks (every frame) | dynamic IoU | precision | recall |", "|---|---|---|---|"]
        out += [f"| {split} | {m['iou_dynamic']:.3f} | {m['precision_dynamic']:.3f} | {m['recall_dynamic']:.3f} |"
                for split, m in masks.items()]
        out.append("")
    if ablation:
        out += ["| RGM offsets (equal, smaller budget) | dynamic IoU | mean IoU |", "|---|---|---|"]
        out += [f"| {v} {m['rgm_offsets']} | {m['iou_dynamic']:.3f} | {m['iou_mean']:.3f} |" for v, m in ablation.items()]
    return "\n".join(out) if out else "(no segmentation metrics found)"


def render_report(cfg: DictConfig, results: dict, figures: dict[str, Path], report_dir: Path, root: Path) -> str:
    """``reports/results.md``: the tables and figures of one evaluation run."""
    import os

    def rel(path: Path) -> str:
        return os.path.relpath(path, report_dir)

    trained = [n for n in results if n not in TrivialForecaster.KINDS]
    learned_beat = {
        n: all(results[n]["mse"] < results[b]["mse"] for b in results if b in TrivialForecaster.KINDS)
        for n in trained
    }
    windows = next(iter(results.values()))["test_windows"] if results else 0
    seconds = {}
    for name in trained:
        saved = _read_json(root / cfg.predictor.metrics_dir / f"{name}.json")
        if saved:
            seconds[name] = saved["mode1"]["seconds"] + saved["mode2"]["seconds"]
    lines = [
        "# dynocc results",
        "",
        f"Generated by the `evaluate` stage ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"{platform.machine()}, torch {torch.__version__}, {cfg.trainer.num_threads} threads). Data: "
        f"`{cfg.data.source}` ({cfg.data.root}); {windows} non-overlapping test windows of "
        f"{cfg.predictor.window} frames, {cfg.predictor.observed} observed and "
        f"{cfg.predictor.window - cfg.predictor.observed} predicted (0.1 s steps). Means over the "
        "predicted frames with the standard error over test windows. Lower is better; the best of "
        "each column is in bold.",
        "",
        "## Occupancy prediction",
        "",
        prediction_table(results),
        "",
    ]
    if seconds:
        lines.append("Training time (mode 1 + mode 2, this machine): "
                     + ", ".join(f"{n} {s:.0f} s" for n, s in seconds.items()) + ".")
        lines.append("")
    penalty = 2 * cfg.grid.size_cells
    if any(r["image_similarity"] is not None and r["image_similarity"] >= penalty for r in results.values()):
        lines.append(f"An Image Similarity of H + W = {penalty} cells or more means a model's predictions never "
                     "reached one of the three classes (occupied p >= 0.85, free p < 0.20) over a whole "
                     "window: the missing-class penalty.")
        lines.append("")
    beaten = [n for n, ok in learned_beat.items() if not ok]
    if trained:
        lines.append(
            "Every learned model beats both trivial baselines on MSE." if not beaten else
            "Learned models that do **not** beat both trivial baselines on MSE: "
            + ", ".join(beaten) + " (reported as measured, not hidden)."
        )
        lines.append("")
    lines += [
        "The paper's table (Waymo, full-size models trained on a GPU), for reference:",
        "",
        paper_table(),
        "",
        f"![per-horizon curves]({rel(figures['curves'])})",
        "",
        f"![qualitative]({rel(figures['qualitative'])})",
        "",
        "## Static / dynamic segmentation",
        "",
        segmentation_section(root),
        "",
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- README

README_BEGIN = "<!-- results:begin (generated from reports/results.md by `make results`) -->"
README_END = "<!-- results:end -->"


def readme_with_results(readme: str, report: str, report_dir: str = "reports") -> str:
    """``readme`` with the text between :data:`README_BEGIN` and :data:`README_END` replaced
    by ``report`` (its title dropped, headings moved one level down, relative image links
    rewritten from ``report_dir`` to the README's folder)."""
    import os
    import re

    if README_BEGIN not in readme or README_END not in readme:
        raise ValueError(f"the README has no {README_BEGIN!r} ... {README_END!r} block")
    lines = report.splitlines()
    if lines and lines[0].startswith("# "):
        lines = lines[1:]
    body = "\n".join(("#" + line) if line.startswith("#") else line for line in lines).strip()

    def relink(match: re.Match) -> str:
        target = match.group(2)
        if "://" in target or target.startswith("/"):
            return match.group(0)
        return f"{match.group(1)}({os.path.normpath(os.path.join(report_dir, target))})"

    body = re.sub(r"(!\[[^\]]*\])\(([^)]+)\)", relink, body)
    head, rest = readme.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    return f"{head}{README_BEGIN}\n{body}\n{README_END}{tail}"


def main(argv: list[str] | None = None) -> int:
    """``python -m dynocc.stages.evaluate --readme README.md --report reports/results.md``:
    copy the report into the README's results block."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__.split("\n")[0])
    parser.add_argument("--readme", default="README.md")
    parser.add_argument("--report", default="reports/results.md")
    args = parser.parse_args(argv)
    readme, report = Path(args.readme), Path(args.report)
    if not report.exists():
        print(f"{report} does not exist: run `dvc repro` first")
        return 1
    io.write_text(readme, readme_with_results(readme.read_text(), report.read_text(), str(report.parent)))
    print(f"updated {readme} from {report}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
