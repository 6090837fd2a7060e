"""The backends the streaming forecaster runs its networks on, and their precisions.

* ``"torch"``: the modules as they are, eager, in 32 bits or under bf16 autocast
  (:func:`network_context`);
* ``"onnxruntime"`` (32 bits) and ``"openvino"`` (32 bits, or bf16 with
  ``precision="bf16"`` on AMX / AVX-512 BF16 CPUs): the segmenter's network and the
  predictor family's free-running forecast (the whole window, ``observed`` steps then the
  predicted ones, residual head included, as ``PredictorFamily.predict_future`` computes it)
  exported once with ``torch.onnx`` for the forecaster's fixed shapes
  (:func:`exported_modules`) and run by that runtime. Everything around them (the ego-motion
  warps, the grids) stays in torch and numpy. Each export is checked against torch (32 bits)
  on a random input before use: a largest difference above :data:`PARITY_TOLERANCE` (in
  bf16, a mean difference above :data:`BF16_PARITY_TOLERANCE`) refuses the backend. Needs
  ``pip install 'dynocc[onnx]'`` (onnxruntime, onnx, openvino).

Measured on the 2-core reference CPU: ``reports/latency.md``.
"""

from __future__ import annotations

import copy
import logging
import tempfile
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch

from dynocc.errors import ConfigError
from dynocc.lit.precision import cpu_supports_bf16

log = logging.getLogger(__name__)

PRECISIONS = ("32", "bf16")
BACKENDS = ("torch", "onnxruntime", "openvino")

PARITY_TOLERANCE = 1e-4  # 32 bits against torch's 32 bits
BF16_PARITY_TOLERANCE = 5e-3  # OpenVINO in bf16: mean difference from torch's 32 bits
EXPORTED_BACKENDS = ("onnxruntime", "openvino")


def _import(backend: str):
    try:
        import onnx  # noqa: F401  (torch.onnx.export needs it)

        if backend == "openvino":
            import openvino

            return openvino
        import onnxruntime

        return onnxruntime
    except ImportError:
        raise ConfigError(
            f"backend={backend} needs onnx and {backend}: pip install 'dynocc[onnx]'"
        ) from None


class _Runner:
    """One exported network in ONNX Runtime or OpenVINO: ``run({name: array}) -> array``."""

    def __init__(
        self,
        module: torch.nn.Module,
        example: tuple[torch.Tensor, ...],
        names: list[str],
        backend: str,
        precision: str,
    ) -> None:
        runtime = _import(backend)
        threads = torch.get_num_threads()
        with tempfile.TemporaryDirectory(prefix="dynocc-onnx-") as folder:
            path = Path(folder) / "network.onnx"
            with torch.no_grad():
                torch.onnx.export(
                    module,
                    example,
                    str(path),
                    input_names=names,
                    output_names=["out"],
                    dynamo=False,
                )
            if backend == "openvino":
                core = runtime.Core()
                model = core.read_model(str(path))
                hint = "bf16" if precision == "bf16" else "f32"
                compiled = core.compile_model(
                    model,
                    "CPU",
                    {
                        "INFERENCE_PRECISION_HINT": hint,
                        "INFERENCE_NUM_THREADS": threads,
                        "PERFORMANCE_HINT": "LATENCY",
                    },
                )
                # a port may carry several tensor names; the one given at export is the key
                self.inputs = [
                    next(n for n in port.get_names() if n in names) for port in compiled.inputs
                ]
                self._request = compiled.create_infer_request()
                self._output = compiled.output(0)
                self._session = None
            else:
                options = runtime.SessionOptions()
                options.intra_op_num_threads = threads
                options.inter_op_num_threads = 1
                self._session = runtime.InferenceSession(
                    str(path), options, providers=["CPUExecutionProvider"]
                )
                self.inputs = [i.name for i in self._session.get_inputs()]
        self.backend, self.precision = backend, precision

    def run(self, feeds: dict[str, torch.Tensor]) -> np.ndarray:
        """The output for ``feeds``; inputs the exported graph does not read (a family that
        reads no mask has no ``mask``) are left out."""
        arrays = {
            name: np.ascontiguousarray(feeds[name].detach().float().numpy()) for name in self.inputs
        }
        if self._session is not None:
            return self._session.run(None, arrays)[0]
        # OpenVINO reads the arrays in place (the call is synchronous); the output buffer is
        # the request's own, overwritten by the next call, so it is copied out
        out = self._request.infer(arrays, share_inputs=True)[self._output]
        return np.array(out, dtype=np.float32)

    def check(self, what: str, expected: torch.Tensor, got: np.ndarray) -> float:
        """The largest difference from torch's 32 bits; ConfigError past the tolerance: the
        largest difference in 32 bits (:data:`PARITY_TOLERANCE`), the mean one in bf16
        (:data:`BF16_PARITY_TOLERANCE`), whose 3 significant digits move single cells."""
        difference = np.abs(expected.numpy() - got) if got.size else np.zeros(1)
        largest, mean = float(difference.max()), float(difference.mean())
        bf16 = self.precision == "bf16"
        measured, tolerance = (mean, BF16_PARITY_TOLERANCE) if bf16 else (largest, PARITY_TOLERANCE)
        if not measured <= tolerance:
            raise ConfigError(
                f"{self.backend}'s {what} ({self.precision}) differs from torch by "
                f"{measured:.2e} ({'mean' if bf16 else 'largest'}; > {tolerance}): use "
                "backend=torch"
            )
        return largest


class OnnxSegmenterNetwork(torch.nn.Module):
    """Stands in for ``SegmenterModule.net`` (inference only, fixed input shape)."""

    def __init__(
        self, net: torch.nn.Module, channels: int, size: int, backend: str, precision: str
    ) -> None:
        super().__init__()
        net = net.eval()
        # an input of the kind the network reads: a one-hot SGM and 0/1 RGM channels
        classes = torch.randint(0, 4, (1, size, size))
        one_hot = torch.nn.functional.one_hot(classes, 4).permute(0, 3, 1, 2).float()
        changes = (torch.rand(1, channels - 4, size, size) > 0.95).float()
        example = torch.cat([one_hot, changes], dim=1)
        self.runner = _Runner(net, (example,), ["input"], backend, precision)
        with torch.inference_mode():
            expected = net(example).softmax(dim=1)
        # compared as class probabilities (what the mask thresholds): logits reach tens,
        # where bf16's 3 significant digits differ by tenths
        got = torch.from_numpy(self.runner.run({"input": example})).softmax(dim=1).numpy()
        self.parity = self.runner.check("segmenter", expected, got)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.runner.run({"input": inputs}))


class _FamilyForecast(torch.nn.Module):
    """``family.predict_future`` of ``module`` as a function of (masses, mask, footprint):
    what is exported (``footprint`` as 0/1, read by a compensated model with
    ``footprint="learned"`` only)."""

    def __init__(self, module) -> None:
        super().__init__()
        self.module = module

    def forward(
        self, masses: torch.Tensor, mask: torch.Tensor, footprint: torch.Tensor
    ) -> torch.Tensor:
        batch = {"masses": masses, "mask": mask, "true_mask": mask, "footprint": footprint > 0.5}
        return self.module.family.predict_future(self.module, batch)


_FORECAST_INPUTS = ["masses", "mask", "footprint"]


class OnnxFamily:
    """Stands in for a ``PredictorModule.family`` at inference: ``predict_future`` runs the
    exported forecast of windows of ``frames`` frames; every other attribute is the
    family's own."""

    def __init__(self, module, frames: int, size: int, backend: str, precision: str) -> None:
        self.family = module.family
        forecast = _FamilyForecast(module).eval()
        masses = torch.rand(1, frames, 2, size, size) * 0.5
        mask = (torch.rand(1, frames, 1, size, size) > 0.9).float()
        footprint = (torch.rand(1, frames, 1, size, size) > 0.9).float()
        example = (masses, mask, footprint)
        self.runner = _Runner(forecast, example, _FORECAST_INPUTS, backend, precision)
        with torch.inference_mode():
            expected = forecast(*example)
        got = self.runner.run(dict(zip(_FORECAST_INPUTS, example)))
        self.parity = self.runner.check("predictor", expected, got)

    def predict_future(self, module, batch: dict) -> torch.Tensor:
        footprint = batch.get("footprint")
        if footprint is None:
            footprint = torch.zeros_like(batch["mask"])
        feeds = {"masses": batch["masses"], "mask": batch["mask"], "footprint": footprint}
        return torch.from_numpy(self.runner.run(feeds))

    def __getattr__(self, name: str):
        return getattr(self.family, name)


def check_precision(precision: str) -> None:
    """ConfigError unless ``precision`` is one of :data:`PRECISIONS`."""
    if precision not in PRECISIONS:
        raise ConfigError(f"precision must be one of {PRECISIONS}, got {precision!r}")


def runtime_precision(precision: str, backend: str) -> str:
    """The precision ``backend`` runs ``precision`` in: ConfigError for an unknown backend or
    bf16 on ONNX Runtime; ``"32"``, with a warning, for bf16 on a CPU without native bf16."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "onnxruntime" and precision != "32":
        raise ConfigError(
            "backend=onnxruntime runs 32 bits: precision=bf16 needs torch or openvino"
        )
    if precision == "bf16" and not cpu_supports_bf16():
        log.warning("precision=bf16: this CPU has no native bf16; running in 32 bits")
        precision = "32"
    return precision


def network_context(bf16: bool):
    """The context the torch networks run in: bf16 autocast, or nothing."""
    return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext()


def exported_modules(
    segmenter,
    predictor,
    rgm_channels: int,
    frames: int,
    size: int,
    backend: str,
    precision: str,
):
    """``(segmenter, predictor)``: copies of the modules (either may be None) whose networks
    run on the exported ``backend``: the segmenter's ``net`` for ``(1, 4 + rgm_channels,
    size, size)`` inputs (a one-hot SGM and the RGMs it reads), the predictor's family for windows of
    ``frames`` frames of ``size x size`` cells. The modules passed in are left as they
    are."""
    if segmenter is not None:
        segmenter = copy.deepcopy(segmenter)
        channels = 4 + rgm_channels
        segmenter.net = OnnxSegmenterNetwork(segmenter.net, channels, size, backend, precision)
    if predictor is not None:
        predictor = copy.deepcopy(predictor)
        predictor.family = OnnxFamily(predictor, frames, size, backend, precision)
    return segmenter, predictor


__all__ = [
    "BACKENDS",
    "BF16_PARITY_TOLERANCE",
    "EXPORTED_BACKENDS",
    "PARITY_TOLERANCE",
    "PRECISIONS",
    "OnnxFamily",
    "OnnxSegmenterNetwork",
    "check_precision",
    "exported_modules",
    "network_context",
    "runtime_precision",
]
