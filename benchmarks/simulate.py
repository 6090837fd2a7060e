"""Time the simulator on one core: building one segment's world and each simulated frame.

Usage: ``python benchmarks/simulate.py [--frames N] [--index I]``. Prints one JSON line.

The world is the demo's (``conf/data/sim.yaml``): the town, its traffic and pedestrians,
warmed up, then stepped at the LiDAR rate with one sweep per frame, exactly as the
``simulate`` stage makes a segment (labels included). ``world_s`` is the construction
(town and warm-up), ``frame_ms`` the median milliseconds per frame after it (world step,
sweep and labels); ``points`` the mean returns per sweep.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

try:
    import dynocc  # noqa: F401
except ImportError:  # not installed: run from a checkout
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

import numba  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from dynocc.config import validate_config  # noqa: E402
from dynocc.config.compose import compose_conf  # noqa: E402
from dynocc.data.sim.source import simulate_segment  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="frames to time")
    parser.add_argument("--index", type=int, default=0, help="segment index (seed 0)")
    args = parser.parse_args(argv)
    numba.set_num_threads(1)
    overrides = [f"data.sim.frames_per_segment={args.frames + 1}"]
    sim_cfg = OmegaConf.to_object(validate_config(compose_conf(overrides)).data.sim)
    frames = iter(simulate_segment(sim_cfg, seed=0, index=args.index))
    started = time.perf_counter()
    first = next(frames)  # builds the world (town and warm-up), then the first sweep
    world_s = time.perf_counter() - started
    times, points = [], [first.num_points]
    for _ in range(args.frames):
        started = time.perf_counter()
        frame = next(frames)
        times.append(time.perf_counter() - started)
        points.append(frame.num_points)
    result = {
        "benchmark": "simulate",
        "frames": args.frames,
        "world_s": round(world_s, 3),
        "frame_ms": round(1000 * float(np.median(times)), 1),
        "points": int(np.mean(points)),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
