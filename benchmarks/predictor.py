"""Time the occupancy predictors on this machine: one training step and one inference.

Usage: ``python benchmarks/predictor.py [--grid N] [--batch B] [--threads T] [--repeats R]
[--config demo|paper] [--models double_prong,prednet,...] [--precisions fp32,bf16]``. Prints
one JSON line per model: parameters, milliseconds per training step (mode 1 loss, backward,
Adam step; batch ``B`` of 20-frame windows of ``N x N`` random valid masses) and per 15-step
inference (batch 1, 5 observed frames, ``torch.inference_mode``), medians over ``--repeats``
after one warm-up, for each precision side by side (``train_step_ms_fp32``,
``train_step_ms_bf16``, ...; bf16 is ``torch.autocast("cpu", torch.bfloat16)``, what
``trainer.precision=bf16-mixed`` runs, and is left out on a CPU without native bf16), and
``bf16_speedup_train`` / ``bf16_speedup_inference``, measured in the same run.
``--config demo`` uses the network sizes of ``conf/`` (``predictor.networks``), ``paper``
those of ``conf/experiment/paper.yaml``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

try:
    import dynocc  # noqa: F401
except ImportError:  # not installed: run from a checkout
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

import torch  # noqa: E402

from dynocc.config.compose import composed_params  # noqa: E402
from dynocc.lit.families import family_names  # noqa: E402
from dynocc.lit.precision import cpu_supports_bf16  # noqa: E402
from dynocc.lit.predictor import PredictorModule  # noqa: E402


def random_batch(batch: int, grid: int, window: int = 20, seed: int = 0) -> dict:
    generator = torch.Generator().manual_seed(seed)
    occupied = torch.rand((batch, window, 1, grid, grid), generator=generator)
    free = (1 - occupied) * torch.rand((batch, window, 1, grid, grid), generator=generator)
    mask = (torch.rand((batch, window, 1, grid, grid), generator=generator) > 0.95).float()
    return {"masses": torch.cat([occupied, free], dim=2), "mask": mask, "true_mask": mask}


def median_ms(function, repeats: int) -> float:
    function()  # warm-up
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append((time.perf_counter() - started) * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--grid", type=int, default=64)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--config", choices=("demo", "paper"), default="demo")
    parser.add_argument("--models", default=",".join(family_names()))
    parser.add_argument("--precisions", default="fp32,bf16")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    overrides = ["experiment=paper"] if args.config == "paper" else []
    networks = composed_params(overrides)["predictor"]["networks"]
    train_batch = random_batch(args.batch, args.grid)
    infer_batch = random_batch(1, args.grid, seed=1)
    unknown = sorted(set(args.precisions.split(",")) - {"fp32", "bf16"})
    if unknown:
        parser.error(f"--precisions takes fp32 and bf16, got {unknown}")
    precisions = [p for p in args.precisions.split(",") if p != "bf16" or cpu_supports_bf16()]
    for name in args.models.split(","):
        module = PredictorModule(
            family_name=name, network_kwargs=dict(networks.get(name) or {}), mode=1
        )
        optimizer = torch.optim.Adam(module.parameters(), lr=1e-4)
        row = {
            "model": name,
            "config": args.config,
            "grid": args.grid,
            "batch": args.batch,
            "threads": args.threads,
            "parameters": module.parameter_count,
            "cpu_bf16": cpu_supports_bf16(),
        }
        for precision in precisions:
            autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")

            def train_step(module=module, optimizer=optimizer, autocast=autocast):
                optimizer.zero_grad()
                with autocast:
                    loss, _ = module.compute_loss(train_batch, training=True)
                loss.backward()
                optimizer.step()

            def infer(module=module, autocast=autocast):
                with torch.inference_mode(), autocast:
                    module.predict_future(infer_batch)

            module.train()
            row[f"train_step_ms_{precision}"] = round(median_ms(train_step, args.repeats), 1)
            module.eval()
            row[f"inference_ms_{precision}"] = round(median_ms(infer, args.repeats), 1)
        if {"fp32", "bf16"} <= set(precisions):
            row["bf16_speedup_train"] = round(
                row["train_step_ms_fp32"] / row["train_step_ms_bf16"], 2
            )
            row["bf16_speedup_inference"] = round(
                row["inference_ms_fp32"] / row["inference_ms_bf16"], 2
            )
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
