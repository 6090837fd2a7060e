"""The ``segmenter_ablation`` stage: the RGM time-offset ablation as one table and bar plot.

Reads ``metrics/segmenter_ablation/<variant>.json`` (written by the foreach stage
``train_segmenter_ablation``) and writes ``metrics/segmenter_ablation.json`` (variant ->
metrics), ``plots/segmenter_ablation.json`` (a DVC bar plot of dynamic IoU per variant)
and ``plots/segmenter_ablation.png``; logged under the ablation's MLflow parent.
"""

from __future__ import annotations

import json
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from dynocc import io
from dynocc.config import validate_config
from dynocc.errors import ConfigError
from dynocc.mlflow_runs import SweepContext
from dynocc.stages import tracked_run
from dynocc.stages.train_segmenter import ablation_sweep

COLUMNS = ("iou_dynamic", "iou_static", "iou_mean", "precision_dynamic", "recall_dynamic")


def run(
    cfg: DictConfig | dict, sweep: SweepContext | None = None, output_dir: Path = Path(".")
) -> dict:
    cfg = validate_config(cfg)
    variant_dir = Path(cfg.paths.metrics) / "segmenter_ablation"  # the variants' metrics (inputs)
    table_path = output_dir / cfg.paths.metrics / "segmenter_ablation.json"
    plot_data_path = output_dir / cfg.paths.plots / "segmenter_ablation.json"
    plot_path = output_dir / cfg.paths.plots / "segmenter_ablation.png"
    files = sorted(variant_dir.glob("*.json"))
    if not files:
        raise ConfigError(
            f"no ablation results in {variant_dir}: run train_segmenter_ablation first"
        )
    table = {}
    for path in files:
        result = json.loads(path.read_text())
        table[result["variant"]] = {
            "rgm_offsets": result["rgm_offsets"],
            **{k: result[k] for k in COLUMNS},
            "rgm_threshold_iou_dynamic": result["rgm_threshold"].get("iou_dynamic"),
            "best_epoch": result.get("best_epoch"),
            "select_on": result["select_on"],
        }
    order = sorted(table, key=lambda v: (len(table[v]["rgm_offsets"]), table[v]["rgm_offsets"]))
    table = {v: table[v] for v in order}
    io.write_json(table_path, table)
    io.write_json(
        plot_data_path,
        [{"variant": v, "iou_dynamic": m["iou_dynamic"]} for v, m in table.items()],
    )

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 3.5))
    labels = [f"{v}\n{table[v]['rgm_offsets']}" for v in table]
    axis.bar(labels, [m["iou_dynamic"] for m in table.values()], color="#2ca02c")
    axis.set_ylabel("dynamic IoU (test)")
    axis.set_title("RGM time offsets (equal training budget)")
    axis.set_ylim(0, 1)
    for i, m in enumerate(table.values()):
        axis.text(i, m["iou_dynamic"] + 0.02, f"{m['iou_dynamic']:.3f}", ha="center", fontsize=9)
    figure.tight_layout()
    io.save_figure(plot_path, figure)
    plt.close(figure)

    group_cfg = OmegaConf.merge(cfg, {"segmenter": {"ablation_group": "rgm_offsets"}})
    with tracked_run(
        cfg,
        "segmenter_ablation",
        sweep=sweep or ablation_sweep(group_cfg),
        params={"variants": list(table)},
    ) as tracker:
        tracker.log_metrics({f"{v}.iou_dynamic": m["iou_dynamic"] for v, m in table.items()})
        tracker.log_artifact(table_path)
        tracker.log_artifact(plot_path, "figures")
    return table
