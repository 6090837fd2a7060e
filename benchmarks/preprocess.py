"""Preprocessing speed at Waymo scale: milliseconds per frame for each step, one core.

Simulates one segment with the full Waymo top-LiDAR geometry (64 x 2650 returns), then
runs the preprocessing of :mod:`dynocc.representations` on it after a JIT warm-up and
prints JSON. The predecessors' Python took about 3000 ms per 166k-point sweep on this
machine class (2300 ms ground removal, 650 ms ray tracing); the target is < 30 ms.

    python benchmarks/preprocess.py [--frames 30] [--ground mrf|rings]
        [--free-space all_returns|nonground_returns|border_rays ...]

With several ``--free-space`` options, one JSON line each, on the same simulated frames.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import numba  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from dynocc.config import validate_config  # noqa: E402
from dynocc.config.compose import compose_conf  # noqa: E402
from dynocc.data.frame import Segment  # noqa: E402
from dynocc.data.sim.source import simulate_segment  # noqa: E402
from dynocc.grids import FREE_SPACE_OPTIONS  # noqa: E402
from dynocc.representations import STEPS, segment_representations  # noqa: E402
from dynocc.stages.preprocess import representation_params  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--ground", default="mrf", choices=("mrf", "rings"))
    parser.add_argument("--azimuth-steps", type=int, default=2650)
    parser.add_argument(
        "--free-space", nargs="+", default=["all_returns"], choices=FREE_SPACE_OPTIONS
    )
    args = parser.parse_args()
    numba.set_num_threads(1)

    cfg = validate_config(
        compose_conf(
            [
                f"data.sim.lidar.azimuth_steps={args.azimuth_steps}",
                f"data.sim.frames_per_segment={args.frames}",
                f"preprocess.ground_method={args.ground}",
            ]
        )
    )
    sim_cfg = OmegaConf.to_object(cfg.data.sim)
    frames = list(simulate_segment(sim_cfg, seed=cfg.seed, index=0))

    def segment() -> Segment:
        return Segment("bench", "sim", len(frames), lambda: iter(frames))

    for free_space in args.free_space:
        params = representation_params(cfg)
        params.free_space = free_space
        warm = Segment("warm", "sim", 3, lambda: iter(frames[:3]))
        segment_representations(warm, params)  # JIT
        started = time.perf_counter()
        _, stats = segment_representations(segment(), params)
        wall_ms = 1000 * (time.perf_counter() - started) / len(frames)
        step_ms = {step: round(1000 * stats.seconds[step] / stats.frames, 3) for step in STEPS}
        total = sum(step_ms.values())
        print(
            json.dumps(
                {
                    "frames": stats.frames,
                    "points_per_frame": round(stats.points / stats.frames),
                    "ground_method": args.ground,
                    "free_space": free_space,
                    "ms_per_frame": step_ms,
                    "ms_per_frame_total": round(total, 3),
                    "ms_per_frame_wall": round(wall_ms, 3),
                    "threads": numba.get_num_threads(),
                    "predecessor_ms_per_frame": 3000,
                    "speedup_vs_predecessor": round(3000 / total, 1),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
