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
        [--mode 2] [--threads 1] [--eval-scenes 16] [--size 96] [--warmup-steps 0]
        [--decay constant|cosine] [--full-weight W] [--dynamic-weight W]

``--size``: the scenes' grid cells per side (the test's run uses 80); ``--warmup-steps``
and ``--decay``: the learning-rate schedule (:func:`dynocc.lit.learnability.lr_factor`);
``--lr``, ``--full-weight``, ``--dynamic-weight``, ``--precision``: override the family's.
The test's run of ``double_prong_flow``::

    python benchmarks/learnability.py --families double_prong_flow --steps 300 --size 80
        --mode 2 --lr 2e-3 --warmup-steps 20 --decay cosine --full-weight 0.1
        --dynamic-weight 20 --precision bf16-mixed --threads 2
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

from dynocc.data.synthetic_motion import SceneParams  # noqa: E402
from dynocc.lit.families import family_names  # noqa: E402
from dynocc.lit.learnability import (  # noqa: E402
    LR_DECAYS,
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
    parser.add_argument("--lr", type=float, default=None, help="default: the family's, else 2e-3")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--eval-scenes", type=int, default=16)
    parser.add_argument("--precision", default=None, help="default: the family's, else 32-true")
    parser.add_argument("--config", default=str(ROOT / "conf" / "predictor" / "default.yaml"))
    parser.add_argument("--no-references", action="store_true")
    parser.add_argument("--size", type=int, default=96, help="grid cells per side")
    parser.add_argument("--warmup-steps", type=int, default=0)
    parser.add_argument("--decay", default="constant", choices=LR_DECAYS)
    parser.add_argument("--full-weight", type=float, default=None)
    parser.add_argument("--dynamic-weight", type=float, default=None)
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore")
    logging.getLogger("lightning").setLevel(logging.ERROR)
    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
    torch.set_num_threads(args.threads)
    registered = family_names()
    families = args.families or [
        f for f in (*PAPER_FAMILIES, "double_prong_flow") if f in registered
    ]
    params = SceneParams(size=args.size)
    common = {"threads": args.threads, "batch_size": args.batch_size, "size": args.size}
    if not args.no_references:
        scenes = held_out_scenes(args.eval_scenes, params)
        for name, forecaster in reference_forecasters(params).items():
            started = time.perf_counter()
            metrics = score_forecaster(forecaster, scenes)
            row = {"family": name, "steps": 0, "seconds": 0.0, **common}
            row["eval_seconds"] = round(time.perf_counter() - started, 1)
            print(json.dumps({**row, **{k: round(v, 4) for k, v in metrics.items()}}), flush=True)
    for family in families:
        network, training = demo_settings(family, args.config)
        overrides = {"lr": 2e-3, **module_overrides(training, args.mode)}
        if args.lr is not None:
            overrides["lr"] = args.lr
        if args.precision is not None:
            overrides["precision"] = args.precision
        for key in ("full_weight", "dynamic_weight"):
            if getattr(args, key) is not None:
                overrides[key] = getattr(args, key)
        result = train_on_synthetic(
            family,
            args.steps,
            network,
            mode=args.mode,
            batch_size=args.batch_size,
            eval_scenes=args.eval_scenes,
            params=params,
            warmup_steps=args.warmup_steps,
            decay=args.decay,
            **overrides,
        )
        extra = {"mode": args.mode, "lr": overrides["lr"], "decay": args.decay}
        extra["warmup_steps"] = args.warmup_steps
        extra["full_weight"] = overrides.get("full_weight")
        extra["dynamic_weight"] = overrides.get("dynamic_weight")
        extra["precision"] = overrides.get("precision", "32-true")
        extra["parameters"] = result.module.parameter_count
        print(json.dumps(result.row(**common, **extra)), flush=True)


if __name__ == "__main__":
    main()
