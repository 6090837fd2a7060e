"""Which predictor families learn motion: every registered family trained from scratch for
the same number of optimiser steps on the same synthetic scenes of boxes moving at constant
velocity (:mod:`dynocc.data.synthetic_motion`, :mod:`dynocc.lit.learnability`), scored on the
same held-out scenes; beside them the constant-velocity ego copy and the true-velocity
oracle.

Each family runs at its demo network size (``networks.<family>`` of
``conf/predictor/default.yaml``) as a compensated model with ground-truth masks, with its
own losses and its own training keys there (``training.<family>``: loss weights, precision,
the mode's learning rate; ``--lr`` otherwise). One JSON line per row: ``family``, ``steps``,
``seconds`` (training wall clock, scene generation included), ``threads``, ``mode``,
``lr``, ``precision``, ``moving_soft_iou_1s``, ``moving_soft_iou``, ``moving_mse`` and their
standard errors over the held-out scenes.

    python benchmarks/learnability.py [--steps 300] [--families double_prong prednet ...]
        [--mode 2] [--threads 1] [--eval-scenes 16]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

import torch  # noqa: E402

from dynocc.lit.families import family_names  # noqa: E402
from dynocc.lit.learnability import (  # noqa: E402
    demo_settings,
    held_out_scenes,
    module_overrides,
    reference_forecasters,
    score_forecaster,
    train_on_synthetic,
)

PAPER_FAMILIES = ("double_prong", "prednet", "predrnnpp", "mim")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--families", nargs="*", default=None, help="default: every registered")
    parser.add_argument("--mode", type=int, default=2, help="1 (t+1) or 2 (recursive)")
    parser.add_argument("--lr", type=float, default=2e-3, help="where the family sets none")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--eval-scenes", type=int, default=16)
    parser.add_argument("--precision", default=None, help="default: the family's, else 32-true")
    parser.add_argument("--config", default=str(ROOT / "conf" / "predictor" / "default.yaml"))
    parser.add_argument("--no-references", action="store_true")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore")
    logging.getLogger("lightning").setLevel(logging.ERROR)
    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
    torch.set_num_threads(args.threads)
    registered = family_names()
    families = args.families or [
        f for f in (*PAPER_FAMILIES, "double_prong_flow") if f in registered
    ]
    common = {"threads": args.threads, "batch_size": args.batch_size}
    if not args.no_references:
        scenes = held_out_scenes(args.eval_scenes)
        for name, forecaster in reference_forecasters().items():
            started = time.perf_counter()
            metrics = score_forecaster(forecaster, scenes)
            row = {"family": name, "steps": 0, "seconds": 0.0, **common}
            row["eval_seconds"] = round(time.perf_counter() - started, 1)
            print(json.dumps({**row, **{k: round(v, 4) for k, v in metrics.items()}}), flush=True)
    for family in families:
        network, training = demo_settings(family, args.config)
        overrides = {"lr": args.lr, **module_overrides(training, args.mode)}
        if args.precision is not None:
            overrides["precision"] = args.precision
        result = train_on_synthetic(
            family,
            args.steps,
            network,
            mode=args.mode,
            batch_size=args.batch_size,
            eval_scenes=args.eval_scenes,
            **overrides,
        )
        extra = {"mode": args.mode, "lr": overrides["lr"]}
        extra["precision"] = overrides.get("precision", "32-true")
        extra["parameters"] = result.module.parameter_count
        print(json.dumps(result.row(**common, **extra)), flush=True)


if __name__ == "__main__":
    main()
