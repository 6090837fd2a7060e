"""The ``generate_masks`` stage: predicted dynamic masks for every frame of every split.

Runs the trained segmenter (``masks.checkpoint``) through ``Trainer.predict`` over each
segment of the grid store, batched, and writes beside the store (its own DVC output) the
predicted masks in the format of :mod:`dynocc.store.masks`, and ``metrics/masks.json``: IoU of the predicted masks against the ground truth per split.
Frames without a valid RGM (the first k of a segment) get the stored all-zero RGM.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig
from torch.utils.data import DataLoader, Dataset
from tqdm.auto import tqdm

from dynocc import io
from dynocc.config import validate_config
from dynocc.errors import ConfigError
from dynocc.grids import Cell
from dynocc.lit.checkpoints import module_from_checkpoint
from dynocc.lit.precision import EVALUATION_PRECISION
from dynocc.lit.segmenter import SegmenterModule
from dynocc.lit.segmenter_data import segment_inputs, segmenter_in_channels
from dynocc.metrics.segmentation import confusion_counts, merge_scopes, metrics_from_counts
from dynocc.mlflow_runs import SweepContext
from dynocc.stages import make_trainer, tracked_run
from dynocc.stages.preprocess import checked_store
from dynocc.store import grids as store
from dynocc.store.masks import MANIFEST, write_masks

log = logging.getLogger(__name__)


class _Inputs(Dataset):
    def __init__(self, inputs: np.ndarray):
        self.inputs = torch.from_numpy(inputs)

    def __len__(self) -> int:
        return len(self.inputs)

    def __getitem__(self, index: int) -> dict:
        return {"input": self.inputs[index]}


def run(
    cfg: DictConfig | dict, sweep: SweepContext | None = None, output_dir: Path = Path(".")
) -> dict:
    cfg = validate_config(cfg)
    offsets = [int(k) for k in cfg.segmenter.rgm_offsets]
    checkpoint = Path(cfg.masks.checkpoint)
    if not checkpoint.exists():
        raise ConfigError(
            f"masks.checkpoint {checkpoint} does not exist: run train_segmenter first"
        )
    module = module_from_checkpoint(SegmenterModule, checkpoint)
    if module.hparams.in_channels != segmenter_in_channels(offsets):
        raise ConfigError(
            f"segmenter.rgm_offsets {offsets} give {segmenter_in_channels(offsets)} input channels but "
            f"{checkpoint} was trained with {module.hparams.in_channels}"
        )
    store_dir = Path(cfg.segmenter.store_dir)
    manifest = checked_store(cfg, store_dir)
    out_dir = output_dir / cfg.masks.out_dir
    counts = {
        split: {"occupied": np.zeros(4, np.int64), "all": np.zeros(4, np.int64)}
        for split in store.SPLITS
    }

    with tracked_run(cfg, "generate_masks", sweep=sweep) as tracker:
        trainer = make_trainer(
            cfg,
            1,
            logger=False,
            callbacks=[],
            enable_progress_bar=False,
            precision=EVALUATION_PRECISION,
        )
        for entry in tqdm(
            manifest["segments"], desc="generate_masks", unit="segment", dynamic_ncols=True
        ):
            grids = store.read_segment_grids(store_dir / entry["file"])
            loader = DataLoader(
                _Inputs(segment_inputs(grids, offsets)), batch_size=cfg.masks.batch_size
            )
            batches = trainer.predict(module, loader)
            predicted = torch.cat([b["mask"] for b in batches]).numpy()
            probability = torch.cat([b["probability"] for b in batches]).numpy()
            write_masks(out_dir / "segments" / f"{entry['name']}.npz", predicted, probability)
            occupied = grids.sgm == Cell.OCCUPIED
            counts[entry["split"]]["occupied"] += confusion_counts(
                predicted, grids.dynamic_mask, occupied
            )
            counts[entry["split"]]["all"] += confusion_counts(predicted, grids.dynamic_mask)
        store.write_manifest(
            out_dir / MANIFEST,
            manifest["segments"],
            extra={"checkpoint": str(checkpoint), "store_fingerprint": manifest["fingerprint"]},
        )
        metrics = {
            split: merge_scopes(metrics_from_counts(c["occupied"]), metrics_from_counts(c["all"]))
            for split, c in counts.items()
            if c["all"].sum()
        }
        metrics = {
            split: {k: round(float(v), 5) for k, v in m.items()} for split, m in metrics.items()
        }
        metrics_path = output_dir / cfg.paths.metrics / "masks.json"
        io.write_json(metrics_path, metrics)
        tracker.log_metrics(
            {f"{split}.{k}": v for split, m in metrics.items() for k, v in m.items()}
        )
        tracker.log_artifact(metrics_path)
    return metrics
