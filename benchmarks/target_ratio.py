"""How sure a ratio of two rows' moving soft-IoU at 1 s is, on the test windows at hand.

A target such as "twice the copy's moving soft-IoU at 1 s" is a ratio of two means over the
test windows, and on a few windows it is uncertain. This script scores each row of
``--rows`` on ``evaluate``'s test windows with ``evaluate``'s own scoring (a trained
predictor from ``evaluate.checkpoint_root`` with constant-velocity future poses, or a
baseline rule of ``evaluate.baselines``), keeps each window's moving soft-IoU at 1 s, and
for every row against ``--reference`` (the copy by default) prints:

- ``ratio``: the ratio of the two means over the windows where both have a value (what a
  table of means shows);
- ``ci95``: its 95 % interval from a paired bootstrap over those windows (windows drawn with
  replacement, both rows kept together; ``--resamples``, seeded);
- ``p_at_least``: the share of resamples whose ratio is at least ``--target``;
- ``windows_for_se``: about how many windows would bring the ratio's bootstrap standard
  error to ``--se`` (it falls as one over the root of the number of windows), a size for a
  test split that would decide the target;
- ``infinite_resamples``: resamples whose reference windows all score 0 (an infinite ratio,
  counted in the interval and the share).

On a few windows the bootstrap of a ratio is skewed and its percentile interval tends to
be too narrow: read it as a lower bound on the uncertainty. Rows are those of
``evaluate.models`` (constant-velocity future poses for compensated ones) and the
baselines ``evaluate`` runs on this store.

Usage (from the repository root, after ``dvc repro``; any Hydra override, such as another
store or checkpoint root, goes before the options)::

    python benchmarks/target_ratio.py [override ...] [--rows double_prong_flow_ego ...]
        [--reference constant_velocity_last_frame] [--target 2.0] [--se 0.1]
        [--resamples 10000]

Output: one JSON line per row (its mean, standard error and windows), then one per row
against the reference. A few seconds per row on the demo's 9 windows.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from omegaconf import OmegaConf  # noqa: E402

from dynocc.config import validate_config  # noqa: E402
from dynocc.config.compose import compose_conf  # noqa: E402
from dynocc.lit.precision import EVALUATION_PRECISION  # noqa: E402
from dynocc.stages import make_trainer  # noqa: E402
from dynocc.stages.evaluate import (  # noqa: E402
    _datamodule,
    _load_model,
    baseline_module,
    runnable_baselines,
)

METRIC = "moving_soft_iou_1s"
DEFAULT_ROWS = (
    "double_prong_flow_ego",
    "double_prong_flow_gt_ego",
    "double_prong_flow_none_ego",
    "constant_velocity_objects",
    "constant_velocity_objects_registered",
)


def check_rows(cfg, names: list[str]) -> None:
    """Exit naming every row of ``names`` that ``evaluate`` would not score with ``cfg``:
    neither one of ``evaluate.models`` nor of ``evaluate.baselines``, or a baseline that reads
    motion labels the store does not have. ``_planned`` rows are not scored here."""
    from dynocc.store.grids import read_manifest, store_has_motion_labels

    store = Path(cfg.evaluate.store_dir) / "manifest.json"
    labelled = store.exists() and store_has_motion_labels(read_manifest(store))
    runnable, _ = runnable_baselines(cfg.evaluate.baselines, labelled)
    unknown = [n for n in names if n not in cfg.evaluate.models and n not in runnable]
    if unknown:
        raise SystemExit(
            f"rows {unknown} are not scored by evaluate here (models: "
            f"{list(cfg.evaluate.models)}; baselines: {runnable})"
        )


def window_values(cfg, name: str) -> np.ndarray:
    """``(N,)`` float64: row ``name``'s moving soft-IoU at 1 s on each test window (NaN where
    it does not apply), scored as ``evaluate`` scores it."""
    if name in cfg.evaluate.models:
        module, mask_source = _load_model(cfg, name)
        if module.compensated:  # the table's row (its "_planned" twin: the recorded poses)
            module.future_pose_source = "constant_velocity"
        module.score_training_loss = False
    else:
        module = baseline_module(cfg, name)
        mask_source = module.mask_source
    module.use_metrics(OmegaConf.to_container(cfg.evaluate.metrics, resolve=True))
    trainer = make_trainer(
        cfg, 1, False, [], enable_progress_bar=False, precision=EVALUATION_PRECISION
    )
    trainer.test(module, datamodule=_datamodule(cfg, mask_source or "none"), verbose=False)
    values = module.test_metrics.per_sequence()[METRIC].cpu().numpy()  # (N, S)
    with warnings.catch_warnings():  # a window without a value at 1 s: NaN, not a warning
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(values, axis=1)


def paired_ratio(
    row: np.ndarray, reference: np.ndarray, target: float, resamples: int, seed: int
) -> dict:
    """Ratio of the means of ``row`` and ``reference`` (``(N,)`` per-window values, NaN where
    none) over the windows where both have a value, with its paired-bootstrap 95 % interval,
    standard error and the share of resamples at or above ``target``."""
    both = np.isfinite(row) & np.isfinite(reference)
    row, reference = row[both], reference[both]
    count = int(both.sum())
    if count < 2 or reference.mean() <= 0:
        return {"windows": count, "ratio": None}
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, count, size=(resamples, count))
    numerators, denominators = row[draws].mean(axis=1), reference[draws].mean(axis=1)
    # a resample whose reference windows all score 0: an infinite ratio (NaN if the row's too)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = numerators / denominators
    ratios = ratios[~np.isnan(ratios)]
    finite = ratios[np.isfinite(ratios)]
    return {
        "windows": count,
        "ratio": round(float(row.mean() / reference.mean()), 3),
        # (no interpolation towards an infinite ratio: inf - inf)
        "ci95": [
            round(float(q), 3)
            for q in np.quantile(
                ratios,
                [0.025, 0.975],
                method="linear" if finite.size == ratios.size else "inverted_cdf",
            )
        ],
        "bootstrap_se": float(finite.std(ddof=1)) if finite.size > 1 else None,
        "p_at_least": round(float((ratios >= target).mean()), 3),
        "infinite_resamples": int((~np.isfinite(ratios)).sum()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rows", nargs="+", default=list(DEFAULT_ROWS))
    parser.add_argument("--reference", default="constant_velocity_last_frame")
    parser.add_argument("--target", type=float, default=2.0, help="the ratio asked (default 2)")
    parser.add_argument("--se", type=float, default=0.1, help="ratio SE to size a split for")
    parser.add_argument("--resamples", type=int, default=10000)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, key=value")
    args = parser.parse_args()
    if args.resamples < 100:
        parser.error(f"--resamples must be at least 100, got {args.resamples}")
    logging.disable(logging.WARNING)
    cfg = validate_config(compose_conf(list(args.overrides)))
    names = [args.reference, *[r for r in args.rows if r != args.reference]]
    check_rows(cfg, names)
    values = {}
    for name in names:
        values[name] = window_values(cfg, name)
        finite = values[name][np.isfinite(values[name])]
        line = {"row": name, METRIC: None, "se": None, "windows": int(finite.size)}
        if finite.size:
            line[METRIC] = round(float(finite.mean()), 4)
        if finite.size > 1:
            line["se"] = round(float(finite.std(ddof=1) / np.sqrt(finite.size)), 4)
        print(json.dumps(line), flush=True)
    reference = values.pop(args.reference)
    for name, row in values.items():
        line = paired_ratio(row, reference, args.target, args.resamples, int(cfg.seed))
        spread = line.get("bootstrap_se")
        if spread is not None:  # the SE falls as one over the root of the windows
            line["windows_for_se"] = int(np.ceil(line["windows"] * (spread / args.se) ** 2))
            line["bootstrap_se"] = round(spread, 3)
        print(json.dumps({"row": name, "against": args.reference, **line}), flush=True)


if __name__ == "__main__":
    main()
