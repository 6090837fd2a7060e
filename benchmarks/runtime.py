"""Latency of the streaming forecaster (dynocc.runtime) per sweep, at Waymo scale.

Simulates one segment with the Waymo top-LiDAR geometry (64 x 2650 returns per sweep) and
streams it through :class:`dynocc.runtime.StreamingForecaster` with the networks of a
configuration (``demo``: conf/ as committed; ``paper``: ``experiment=paper``), freshly
initialised: latency does not depend on the weights, so no trained run is needed. Prints one
JSON line per (configuration, lever): ``total_ms_p50`` / ``_p99``, the same per step
(ground, sgm, rgm, eogm, segmenter, predictor), the precision and the threads, and
``own_frames_ms_p50`` / ``_p99``: the forecast in each future frame's own vehicle frame,
which a compensated model makes only when it is asked for (outside ``update``'s timings;
asked here right after every update, untimed by ``total``). The first
``--warmup`` sweeps (JIT compilation, caches) are not timed.

Levers, measured against each other in one run (``--levers``):

* ``fp32``: the networks as trained, 32 bits;
* ``bf16``: bf16 autocast (only where the CPU has native bf16; else reported as fp32);
* ``compile``: ``torch.compile`` of the segmenter's and the predictor's networks;
* ``onnxruntime``, ``openvino``, ``openvino_bf16``: the forecaster's exported backends (the
  segmenter's network and the predictor's forecast exported to ONNX and run by ONNX Runtime
  or OpenVINO, parity-checked against torch first; ``pip install 'dynocc[onnx]'``). The
  untrained residual head gets random weights, or the exporters would fold the network
  away.

With ``--repeats N`` every lever streams the segment N times, the levers interleaved
(lever A, B, ..., then A, B, ... again; the forecaster reset in between, so each pass
starts a fresh stream), one JSON line per pass with its ``repeat`` index, then one
``"summary"`` line per lever with the median and the range of ``total_ms_p50`` and
``total_ms_p99`` over the passes: on shared cores the tail moves by tens of percent between
identical passes, and a single pass does not say how far. ``--observed-frames 5 2`` adds
the predictor's observed window as a lever (fewer frames, fewer recurrent steps; forecasts
then differ from ``evaluate``'s, see ``reports/latency.md``); ``--predictor A B`` streams
several ``predictors`` entries in the same run, interleaved with the levers.

    python benchmarks/runtime.py --config demo paper [--frames 40] [--levers fp32 bf16 ...]
    python benchmarks/runtime.py --levers openvino_bf16 --frames 100 --repeats 5
    python benchmarks/runtime.py --levers openvino_bf16 --observed-frames 5 2 --repeats 3
    python benchmarks/runtime.py --levers fp32 bf16 --repeats 10 \
        --predictor double_prong_predicted_ego double_prong_flow_ego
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

import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from dynocc.config import validate_config  # noqa: E402
from dynocc.config.compose import compose_conf  # noqa: E402
from dynocc.data.sim.source import simulate_segment  # noqa: E402
from dynocc.errors import ConfigError  # noqa: E402
from dynocc.lit.segmenter import SegmenterModule  # noqa: E402
from dynocc.lit.segmenter_data import segmenter_in_channels  # noqa: E402
from dynocc.runtime import StreamingForecaster  # noqa: E402
from dynocc.runtime.replay import latency_summary  # noqa: E402
from dynocc.stages.preprocess import representation_params, store_identity  # noqa: E402
from dynocc.stages.train_predictor import build_module  # noqa: E402

CONFIGS = {"demo": [], "paper": ["experiment=paper"]}
LEVERS = ("fp32", "bf16", "compile", "onnxruntime", "openvino", "openvino_bf16")


def build_forecaster(
    overrides: list[str], entry: str, lever: str, observed_frames: int | None = None
) -> StreamingForecaster:
    cfg = compose_conf(overrides)
    item = cfg.predictors[entry]
    cfg = validate_config(
        compose_conf(
            [
                *overrides,
                f"predictor.family={item.family}",
                f"predictor.mask_source={item.mask_source}",
                f"predictor.ego_motion={item.ego_motion}",
            ]
        )
    )
    torch.manual_seed(0)
    seg = cfg.segmenter
    representation = store_identity(cfg)["params"]
    segmenter = SegmenterModule(
        in_channels=segmenter_in_channels(list(seg.rgm_offsets)),
        width=seg.width,
        dropout=seg.dropout,
        rgm_offsets=[int(k) for k in seg.rgm_offsets],
        representation=representation,
    )
    predictor = build_module(cfg, 2)
    if predictor.residual_head is not None:
        # Untrained, the residual head is zero and an exporter folds the network away.
        torch.nn.init.normal_(predictor.residual_head.conv.weight, std=0.01)
    if lever == "compile":
        segmenter.net = torch.compile(segmenter.net)
        predictor.model = torch.compile(predictor.model)
    return StreamingForecaster(
        representation_params(cfg),
        segmenter,
        predictor,
        precision="bf16" if lever in ("bf16", "openvino_bf16") else "32",
        backend={"onnxruntime": "onnxruntime", "openvino": "openvino"}.get(
            lever.removesuffix("_bf16"), "torch"
        ),
        observed_frames=observed_frames,
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", nargs="+", default=["demo"], choices=sorted(CONFIGS))
    parser.add_argument(
        "--levers", nargs="+", default=["fp32", "bf16", "openvino_bf16"], choices=LEVERS
    )
    parser.add_argument(
        "--predictor",
        nargs="+",
        default=["double_prong_predicted_ego"],
        help="predictors entries, each a lever of its own (interleaved in one run)",
    )
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--warmup", type=int, default=6)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--azimuth-steps", type=int, default=2650)
    parser.add_argument("--repeats", type=int, default=1, help="passes per lever, interleaved")
    parser.add_argument(
        "--observed-frames",
        nargs="+",
        type=int,
        default=[None],
        help="the predictor's observed window (each value a lever of its own; default: as trained)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    sim = validate_config(
        compose_conf(
            [
                f"data.sim.lidar.azimuth_steps={args.azimuth_steps}",
                f"data.sim.frames_per_segment={args.frames + args.warmup}",
            ]
        )
    )
    frames = list(simulate_segment(OmegaConf.to_object(sim.data.sim), seed=0, index=0))
    points = int(np.mean([f.num_points for f in frames]))
    for config in args.config:
        forecasters = {}
        for entry in args.predictor:
            for lever in args.levers:
                for observed in args.observed_frames:
                    try:
                        forecasters[entry, lever, observed] = build_forecaster(
                            CONFIGS[config], entry, lever, observed
                        )
                    except ConfigError as error:  # e.g. onnxruntime not installed
                        skipped = {"predictor": entry, "lever": lever, "skipped": str(error)}
                        print(
                            json.dumps({"config": config, "observed_frames": observed, **skipped})
                        )
        passes: dict[tuple, list[dict]] = {key: [] for key in forecasters}
        for repeat in range(args.repeats):
            for (entry, lever, observed), forecaster in forecasters.items():
                forecaster.reset()
                line = stream_once(forecaster, frames, args, config, entry, lever, points)
                if args.repeats > 1:
                    line["repeat"] = repeat
                passes[entry, lever, observed].append(line)
                print(json.dumps(line), flush=True)
        if args.repeats > 1:
            for (entry, lever, _), lines in passes.items():
                summary = {
                    "config": config,
                    "predictor": entry,
                    "lever": lever,
                    "observed_frames": lines[0]["observed_frames"],
                    "summary": True,
                    "passes": len(lines),
                }
                for key in ("total_ms_p50", "total_ms_p99", "predictor_ms_p99"):
                    values = [line[key] for line in lines if key in line]
                    if values:
                        summary[f"{key}_median"] = round(float(np.median(values)), 1)
                        summary[f"{key}_range"] = [round(min(values), 1), round(max(values), 1)]
                print(json.dumps(summary), flush=True)


def stream_once(forecaster, frames, args, config: str, entry: str, lever: str, points: int) -> dict:
    """One pass of ``frames`` through ``forecaster``: the JSON line of its latencies."""
    started = time.perf_counter()
    records, own_frames_ms = [], []
    deferred = forecaster.predictor is not None and forecaster.predictor.compensated
    for f in frames:
        record = forecaster.update(f.points, f.pose, f.timestamp_us, sensor_origin=f.sensor_origin)
        records.append(record)
        if deferred and record.future is not None and len(records) > args.warmup:
            # a compensated model's own-frame forecast is made on first access, outside
            # update's timings: what it costs when a caller asks for it right away
            asked = time.perf_counter()
            record.future_own_frames  # noqa: B018
            own_frames_ms.append((time.perf_counter() - asked) * 1e3)
    wall_s = time.perf_counter() - started
    summary = latency_summary(records, args.warmup)
    if own_frames_ms:
        summary["own_frames_ms_p50"] = round(float(np.percentile(own_frames_ms, 50)), 3)
        summary["own_frames_ms_p99"] = round(float(np.percentile(own_frames_ms, 99)), 3)
    line = {
        "config": config,
        "lever": lever,
        "predictor": entry,
        "precision": forecaster.precision,
        "threads": torch.get_num_threads(),
        "observed_frames": forecaster.observed,
        "points_per_sweep": points,
        "wall_s": round(wall_s, 1),
        "total_ms_p50": summary["total_ms_p50"],
        "total_ms_p99": summary["total_ms_p99"],
        **summary,
    }
    line["backend"] = forecaster.backend
    if forecaster.backend != "torch":
        line["parity_max_abs"] = max(
            forecaster.segmenter.net.parity, forecaster.predictor.family.parity
        )
    return line


if __name__ == "__main__":
    main()
