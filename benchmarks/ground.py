"""Time both ground-removal methods on one core and score them against exact ground labels.

Usage: ``python benchmarks/ground.py [--source synthetic|sim] [--sweeps N] [--seed S]``.
Prints one JSON line: per method the median and minimum milliseconds per sweep (after JIT
warm-up, numba on 1 thread) and precision / recall of the ground label, over the returns in
the 42.7 m occupancy grid and over all returns, plus the recall of object returns more than
0.25 m above the terrain (synthetic only: it knows every point's height above the terrain).

Sources:
* ``synthetic`` (default): ``tests/synthetic.py``'s street scene, 64 beams x 2650 azimuth
  steps (about 150k returns), on a 2.5 % / 1 % slope with 0.3 m bumps and 0.15 m curbs,
  cars on wheels, a bus, pedestrians, poles and walls.
* ``sim``: the last frame of simulated segment ``seed`` (index 0) with 64 beams x 2650
  azimuth steps.

``ms_per_sweep`` is wall time; ``cpu_ms_per_sweep`` the thread's CPU time, which other
processes on the machine disturb less.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

_HERE = os.path.dirname(os.path.abspath(__file__))
try:
    import dynocc  # noqa: F401
except ImportError:  # not installed: run from a checkout
    sys.path.insert(0, os.path.join(_HERE, "..", "src"))
sys.path.insert(0, os.path.join(_HERE, "..", "tests"))

import numba  # noqa: E402

from dynocc.grids import GridSpec  # noqa: E402
from dynocc.grids.ground import segment_ground_mrf, segment_ground_rings  # noqa: E402


def synthetic_cloud(seed: int):
    from synthetic import street_sweep

    cloud = street_sweep(seed=seed, azimuth_steps=2650)
    return cloud.points, cloud.is_ground, (cloud.height_above_ground_m > 0.25) & ~cloud.is_ground


def simulated_cloud(seed: int):
    from omegaconf import OmegaConf

    from dynocc.config import validate_config
    from dynocc.config.compose import compose_conf
    from dynocc.data.sim.source import simulate_segment

    cfg = validate_config(
        compose_conf(["data.sim.frames_per_segment=2", "data.sim.lidar.azimuth_steps=2650"])
    )
    frame = list(simulate_segment(OmegaConf.to_object(cfg.data.sim), seed=seed, index=0))[-1]
    return frame.points, frame.ground, None


def score(pred: np.ndarray, truth: np.ndarray, region: np.ndarray) -> dict:
    tp = int(np.sum(pred & truth & region))
    return {
        "precision": round(tp / max(1, int(np.sum(pred & region))), 4),
        "recall": round(tp / max(1, int(np.sum(truth & region))), 4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--source", choices=("synthetic", "sim"), default="synthetic")
    parser.add_argument("--sweeps", type=int, default=30)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    numba.set_num_threads(1)

    points, truth, objects = (synthetic_cloud if args.source == "synthetic" else simulated_cloud)(
        args.seed
    )
    half = GridSpec().half_extent_m
    in_grid = (np.abs(points[:, 0]) < half) & (np.abs(points[:, 1]) < half)
    result = {
        "source": args.source,
        "points_per_sweep": int(points.shape[0]),
        "threads": numba.get_num_threads(),
    }
    for name, segment in (("mrf", segment_ground_mrf), ("rings", segment_ground_rings)):
        pred = segment(points)  # JIT warm-up
        times, cpu_times = [], []
        for _ in range(args.sweeps):
            start, cpu_start = time.perf_counter(), time.thread_time()
            segment(points)
            cpu_times.append(time.thread_time() - cpu_start)
            times.append(time.perf_counter() - start)
        entry = {
            "ms_per_sweep": round(1000.0 * float(np.median(times)), 2),
            "ms_per_sweep_min": round(1000.0 * float(np.min(times)), 2),
            "cpu_ms_per_sweep": round(1000.0 * float(np.median(cpu_times)), 2),
            "grid": score(pred, truth, in_grid),
            "all": score(pred, truth, np.ones_like(in_grid)),
        }
        if objects is not None:
            entry["object_recall_grid"] = round(float(np.mean(~pred[objects & in_grid])), 4)
        result[name] = entry
    print(json.dumps(result))


if __name__ == "__main__":
    main()
