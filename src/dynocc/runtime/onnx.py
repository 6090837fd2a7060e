"""ONNX Runtime for the streaming forecaster's networks (``backend="onnxruntime"``).

The segmenter's network and the predictor family's free-running forecast (the whole window,
``observed`` steps then the predicted ones, residual head included, as
``ForecasterFamily.predict_future`` computes it) are exported once with ``torch.onnx`` for
the forecaster's fixed shapes and run by ONNX Runtime; everything around them (the
ego-motion warps, the grids) stays in torch and numpy. Each export is checked against torch
on a random input before use: a difference above :data:`PARITY_TOLERANCE` refuses the
backend. Needs ``pip install 'dynocc[onnx]'`` (onnxruntime and onnx).

Measured on the 2-core reference CPU (see the README, *Online use*): the double prong's
forecast about 1.5 to 2 times faster than eager torch in 32 bits.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import torch

from dynocc.errors import ConfigError

PARITY_TOLERANCE = 1e-4


def _onnxruntime():
    try:
        import onnx  # noqa: F401  (torch.onnx.export needs it)
        import onnxruntime
    except ImportError:
        raise ConfigError(
            "backend=onnxruntime needs onnxruntime and onnx: pip install 'dynocc[onnx]'"
        ) from None
    return onnxruntime


def _session(module: torch.nn.Module, example: tuple[torch.Tensor, ...], names: list[str]):
    ort = _onnxruntime()
    options = ort.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    options.inter_op_num_threads = 1
    with tempfile.TemporaryDirectory(prefix="dynocc-onnx-") as folder:
        path = Path(folder) / "network.onnx"
        with torch.no_grad():
            torch.onnx.export(
                module, example, str(path), input_names=names, output_names=["out"], dynamo=False
            )
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def _check_parity(what: str, expected: torch.Tensor, got: np.ndarray) -> float:
    difference = float(np.abs(expected.numpy() - got).max()) if got.size else 0.0
    if not difference <= PARITY_TOLERANCE:
        raise ConfigError(
            f"ONNX Runtime's {what} differs from torch by {difference:.2e} "
            f"(> {PARITY_TOLERANCE}): use backend=torch"
        )
    return difference


class OnnxSegmenterNetwork(torch.nn.Module):
    """Stands in for ``SegmenterModule.net`` (inference only, fixed input shape)."""

    def __init__(self, net: torch.nn.Module, channels: int, size: int) -> None:
        super().__init__()
        net = net.eval()
        example = torch.rand(1, channels, size, size)
        self.session = _session(net, (example,), ["input"])
        with torch.inference_mode():
            expected = net(example)
        self.parity = _check_parity("segmenter", expected, self._run(example))

    def _run(self, inputs: torch.Tensor) -> np.ndarray:
        return self.session.run(None, {"input": inputs.detach().float().numpy()})[0]

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self._run(inputs))


class _FamilyForecast(torch.nn.Module):
    """``family.predict_future`` of ``module`` as a function of (masses, mask): what is
    exported."""

    def __init__(self, module) -> None:
        super().__init__()
        self.module = module

    def forward(self, masses: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        batch = {"masses": masses, "mask": mask, "true_mask": mask}
        return self.module.family.predict_future(self.module, batch)


class OnnxFamily:
    """Stands in for a ``PredictorModule.family`` at inference: ``predict_future`` runs the
    exported forecast of windows of ``frames`` frames; every other attribute is the
    family's own."""

    def __init__(self, module, frames: int, size: int) -> None:
        self.family = module.family
        forecast = _FamilyForecast(module).eval()
        masses = torch.rand(1, frames, 2, size, size) * 0.5
        mask = (torch.rand(1, frames, 1, size, size) > 0.9).float()
        self.session = _session(forecast, (masses, mask), ["masses", "mask"])
        with torch.inference_mode():
            expected = forecast(masses, mask)
        self.parity = _check_parity("predictor", expected, self._run(masses, mask))

    def _run(self, masses: torch.Tensor, mask: torch.Tensor) -> np.ndarray:
        feeds = {"masses": masses, "mask": mask}  # a family that reads no mask has no "mask"
        inputs = [i.name for i in self.session.get_inputs()]
        return self.session.run(
            None, {name: feeds[name].detach().float().numpy() for name in inputs}
        )[0]

    def predict_future(self, module, batch: dict) -> torch.Tensor:
        return torch.from_numpy(self._run(batch["masses"], batch["mask"]))

    def __getattr__(self, name: str):
        return getattr(self.family, name)


__all__ = ["PARITY_TOLERANCE", "OnnxFamily", "OnnxSegmenterNetwork"]
