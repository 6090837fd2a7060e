"""How much of its observed window a trained predictor uses: the forecast from only the last
``m`` observed frames against the whole window, on ``evaluate``'s test windows.

The streaming forecaster can run a predictor on fewer observed frames than it was trained on
(``StreamingForecaster(observed_frames=m)``, ``stream.observed_frames``): fewer recurrent
steps per sweep, so less latency. Whether that changes the forecast depends on the model.
This script measures it for the predictors of a finished pipeline (run it from the
repository root after ``make demo``). For each predictor and each ``m`` from 1 to one less
than the observed frames it was trained on, it prints one JSON line:

* ``max_abs_difference``: the largest difference of a mass from the whole window's forecast,
  over every cell, frame and window;
* ``mse``: the test MSE of the occupancy probability over the windows (``evaluate``'s
  per-step MSE, averaged over the horizon and the windows), and ``mse_full_window``.

``m = 1`` is measured, but the forecaster refuses it: the future poses extrapolate the motion
between the last two observed ones, and one pose makes the ego stand still.

    python benchmarks/observed_window.py [--predictors double_prong_predicted_ego ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from dynocc.config.compose import compose_conf  # noqa: E402
from dynocc.metrics import mse_per_step, occupancy_probability  # noqa: E402
from dynocc.stages.evaluate import _datamodule, _load_model  # noqa: E402


def last_frames(item: dict, window: int, drop: int) -> dict:
    """A batch of one window without its first ``drop`` frames (every per-frame tensor)."""
    return {
        key: (value[None, drop:] if value.shape[:1] == (window,) else value[None])
        if torch.is_tensor(value)
        else [value]
        for key, value in item.items()
    }


def measure(cfg, name: str) -> list[dict]:
    module, mask_source = _load_model(cfg, name)
    dataset = _datamodule(cfg, mask_source).dataset("test")
    observed, window = int(module.hparams.observed), int(cfg.predictor.window)
    results = {m: {"difference": 0.0, "mse": [], "mse_full": []} for m in range(1, observed)}
    for index in range(len(dataset)):
        item = dataset[index]
        truth = occupancy_probability(item["masses"][observed:].numpy())
        with torch.inference_mode():
            full = module.predict_future(last_frames(item, window, 0))[0].numpy()
            for m, result in results.items():
                module.hparams.observed = m
                try:
                    short = module.predict_future(last_frames(item, window, observed - m))
                finally:
                    module.hparams.observed = observed
                short = short[0].numpy()
                result["difference"] = max(result["difference"], float(np.abs(short - full).max()))
                result["mse"].append(np.mean(mse_per_step(occupancy_probability(short), truth)))
                result["mse_full"].append(np.mean(mse_per_step(occupancy_probability(full), truth)))
    return [
        {
            "predictor": name,
            "trained_observed": observed,
            "observed_frames": m,
            "windows": len(dataset),
            "max_abs_difference": round(result["difference"], 6),
            "mse": round(float(np.mean(result["mse"])), 6),
            "mse_full_window": round(float(np.mean(result["mse_full"])), 6),
        }
        for m, result in results.items()
    ]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--predictors", nargs="+", default=None, help="default: every trained one of evaluate"
    )
    args = parser.parse_args()
    torch.set_num_threads(2)
    cfg = compose_conf([])
    names = args.predictors or [
        name
        for name in cfg.evaluate.models
        if (Path(cfg.evaluate.checkpoint_root) / name / "mode2.ckpt").exists()
    ]
    for name in names:
        for line in measure(cfg, name):
            print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
