"""The streaming occupancy forecaster: one LiDAR sweep in, the grids and 15 future frames out.

:class:`StreamingForecaster` runs the pipeline's own code on one sweep at a time, with
incremental state instead of whole segments:

* ground removal and the SGM: :func:`dynocc.representations.split_returns` and
  :func:`~dynocc.representations.frame_sgm` (what ``preprocess`` runs per frame);
* RGMs: a ring buffer of the last ``max(rgm_offsets)`` SGMs and poses, compared by
  :func:`dynocc.grids.rgm.residual_grid_maps_at` (what ``preprocess`` runs per frame);
* the eOGM: :class:`dynocc.grids.evidential.EvidentialFilter`, the recursive Dempster-Shafer
  filter with ego-motion warp and aging (what ``preprocess`` runs per segment);
* the predicted dynamic mask: the trained segmenter (``SegmenterModule.predict_step``) on
  :func:`dynocc.lit.segmenter_data.encode_input` (what ``generate_masks`` runs);
* the forecast: the trained predictor (``PredictorModule.forecast``) on a window of the last
  ``observed`` eOGMs (rounded to float16 as the grid store keeps them) and masks (what
  ``evaluate`` runs), with future poses extrapolated at constant velocity from the observed
  ones, or a planner's poses when the caller passes them.

Streaming a segment therefore gives the stages' grids (SGM and RGM bit-equal, eOGM equal to
float32 rounding) and ``evaluate``'s predictions (``tests/test_runtime.py``).

A stream misbehaves in ways a segment on disk does not; each case has a documented answer
(``StreamFlags`` says what happened to every sweep; :meth:`StreamingForecaster.update`
never raises):

* **start-up**: until ``max(rgm_offsets)`` sweeps have passed, the missing RGMs are all zero
  and flagged invalid (the segmenter sees "no change", as for a segment's first frames);
  until ``observed`` sweeps are in the window there is no forecast (``future`` None).
* **a dropped sweep or a timestamp gap** (more than ``gap_tolerance`` periods): the RGM
  history and the observed window restart (RGM offsets and the predictor's 0.1 s steps
  count frames, which a gap would make wrong); the eOGM is kept and aged once per missing
  sweep. A gap longer than ``max_gap_s`` resets everything.
* **a timestamp that goes backwards or repeats** (by up to ``max_gap_s``): the sweep is
  rejected, the state is kept. Further back: a new clock (a new recording), everything
  resets.
* **a sweep too early** (less than ``1 / gap_tolerance`` periods after the previous one, e.g.
  a 20 Hz sensor): rejected, since every offset and step here counts 0.1 s sweeps.
* **a pose jump** (a relocalisation: faster than ``max_speed_mps`` or ``max_yaw_rate_rad_s``
  between consecutive sweeps): everything resets, with a warning; the sweep starts afresh.
* **bad points or pose**: non-finite returns are dropped (counted); an empty sweep is a valid
  sweep (no return: every cell occluded, the ego's own cells marked); points of another
  dtype are cast to float32; ``(N, C > 3)`` keeps the first three columns; any other shape, a
  non-numeric array, a pose that is not a finite rigid ``(4, 4)`` transform, a sensor
  origin outside the grid or a timestamp that is not an integral number of microseconds
  rejects the sweep, with the reason, the state kept. Bad ``planned_poses`` are ignored
  with a warning (constant velocity instead).
* **anything else that fails inside a step** (e.g. out of memory in a network): the sweep
  is rejected with the error, and the state is restored to what it was before the sweep.

Units and frames: points ``(N, 3)`` in the vehicle frame (x forward, y left, z up, metres,
origin below the rear axle); poses ``(4, 4)`` world-from-vehicle; timestamps in microseconds.
Every grid of a record is in the current sweep's vehicle frame, :mod:`dynocc.grids`
convention (row ``u = (half - x) / res``, column ``v = (half - y) / res``).
"""

from __future__ import annotations

import copy
import logging
import math
import numbers
import time
from collections import deque
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from dynocc.data.frame import check_rigid
from dynocc.errors import ConfigError, FrameError
from dynocc.grids.evidential import EvidentialFilter
from dynocc.grids.ground import finite_rows
from dynocc.grids.rgm import residual_grid_maps_at
from dynocc.grids.warp import relative_se2
from dynocc.lit.checkpoints import CheckpointError, module_from_checkpoint
from dynocc.lit.ego_frame import window_in_reference_frame
from dynocc.lit.precision import cpu_supports_bf16
from dynocc.lit.predictor import PredictorModule
from dynocc.lit.segmenter import SegmenterModule
from dynocc.lit.segmenter_data import encode_input
from dynocc.metrics.baselines import constant_velocity_poses
from dynocc.representations import (
    RepresentationParams,
    frame_sgm,
    representation_ego_mask,
    split_returns,
)
from dynocc.store.grids import masses_to_float16

log = logging.getLogger(__name__)

#: The per-sweep steps :attr:`ForecastRecord.timings_ms` reports (and ``total``).
STEPS = ("ground", "sgm", "rgm", "eogm", "segmenter", "predictor")
PERIOD_US = 100_000  # 10 Hz, the sweep rate every model here was trained at
DEFAULT_HORIZON = 15  # predicted sweeps of a checkpoint that does not record its window
PRECISIONS = ("32", "bf16")
BACKENDS = ("torch", "onnxruntime", "openvino")


@dataclass
class StreamFlags:
    """What happened to one sweep.

    Attributes:
        accepted: False when the sweep was rejected (``reason`` says why); the forecaster's
            state is then exactly as before the call.
        reason: why the sweep was rejected, or None.
        reset: the state was reset at this sweep (a pose jump or a long gap; ``warnings``).
        gap_frames: sweeps missing before this one (0: none).
        dropped_points: non-finite returns removed.
        rgm_valid: ``(K,)`` bool per ``rgm_offsets``: False where that past sweep is not in
            the history yet (start-up or after a gap); that RGM is all zero.
        window_frames: observed frames in the predictor's window after this sweep.
        warnings: human-readable notes (also logged).
    """

    accepted: bool = True
    reason: str | None = None
    reset: bool = False
    gap_frames: int = 0
    dropped_points: int = 0
    rgm_valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    window_frames: int = 0
    warnings: list[str] = field(default_factory=list)


@dataclass
class ForecastRecord:
    """The output of one :meth:`StreamingForecaster.update`.

    Attributes:
        timestamp_us: the sweep's time (None when it was not an integer).
        pose: ``(4, 4)`` float64 world-from-vehicle pose of the sweep (None if rejected).
        sgm: ``(H, W)`` uint8 SGM (:class:`dynocc.grids.Cell` codes).
        rgm: ``(K, H, W)`` uint8 RGMs, one per ``rgm_offsets`` (see ``flags.rgm_valid``).
        rgm_offsets: the offsets of ``rgm``, frames.
        eogm: ``(2, H, W)`` float32 posterior masses (m_O, m_F).
        dynamic_probability: ``(H, W)`` float32 segmenter probability of "dynamic" (0 off the
            occupied cells); None without a segmenter.
        dynamic_mask: ``(H, W)`` bool predicted dynamic cells; None without a segmenter.
        future: ``(S, 2, H, W)`` float32 predicted masses of the next ``S`` sweeps (0.1 s
            apart) in the *current* vehicle frame; None until the window is full.
        future_own_frames: the same, each in its own future vehicle frame (what ``evaluate``
            scores). A compensated model makes it on first access: the warp of the ``S``
            frames (4 to 6 ms at demo sizes on 2 cores) is then outside ``timings_ms``, and
            a failure in it (out of memory, say) raises there, not in ``update``. An implicit
            model predicts in these frames, so it is always there.
        future_poses: ``(S, 4, 4)`` float64 world-from-vehicle poses those frames assume.
        future_pose_source: ``"constant_velocity"`` or ``"recorded"`` (the caller's planned
            poses).
        timings_ms: wall time per step of :data:`STEPS` and ``total``, milliseconds.
        flags: :class:`StreamFlags`.
    """

    timestamp_us: int | None
    pose: np.ndarray | None = None
    sgm: np.ndarray | None = None
    rgm: np.ndarray | None = None
    rgm_offsets: list[int] = field(default_factory=list)
    eogm: np.ndarray | None = None
    dynamic_probability: np.ndarray | None = None
    dynamic_mask: np.ndarray | None = None
    future: np.ndarray | None = None
    future_poses: np.ndarray | None = None
    future_pose_source: str | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    flags: StreamFlags = field(default_factory=StreamFlags)
    _own_frames: np.ndarray | None = field(default=None, repr=False)
    _make_own_frames: Callable[[], np.ndarray] | None = field(
        default=None, repr=False, compare=False
    )

    @property
    def future_own_frames(self) -> np.ndarray | None:
        """``(S, 2, H, W)`` float32: :attr:`future`, each frame in its own future vehicle
        frame; None until the window is full."""
        if self._own_frames is None and self._make_own_frames is not None:
            self._own_frames = self._make_own_frames()
            self._make_own_frames = None
        return self._own_frames

    @property
    def future_seconds(self) -> np.ndarray:
        """``(S,)`` seconds ahead of each predicted frame."""
        steps = 0 if self.future is None else len(self.future)
        return np.arange(1, steps + 1) * PERIOD_US / 1e6


def _timestamp(value) -> tuple[int | None, str | None]:
    """``(microseconds, None)``, or ``(None, why not)``: an integer (or an integral float)
    within int64; not a bool, a string or a fraction."""
    problem = f"timestamp {value!r} is not an integer number of microseconds"
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        return None, problem
    if not isinstance(value, numbers.Integral):
        if not math.isfinite(float(value)) or float(value) != math.floor(float(value)):
            return None, problem
    stamp = int(value)
    if not -(2**63) <= stamp < 2**63:
        return None, f"timestamp {value!r} is outside int64 microseconds"
    return stamp, None


def _network_context(bf16: bool):
    """The context the torch networks run in: bf16 autocast, or nothing."""
    return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext()


def _representation_of(module, path: Path) -> RepresentationParams:
    recorded = module.hparams.get("representation")
    if not recorded:
        raise CheckpointError(
            f"checkpoint {path} does not record the representation it was trained on "
            "(written before dynocc.runtime): re-run its training stage, or pass "
            "representation= to StreamingForecaster"
        )
    return RepresentationParams.from_dict(recorded)


class StreamingForecaster:
    """Online occupancy forecasting over a stream of sweeps (see the module doc).

    Args:
        params: the representation (grid, ground method, free-space option, RGM offsets,
            eOGM parameters) the models were trained on.
        segmenter: a trained :class:`SegmenterModule` (its ``rgm_offsets`` hyper-parameter
            names its input channels), or None: no dynamic mask (only a predictor that reads
            no mask can then run).
        predictor: a trained :class:`PredictorModule`, or None: grids and masks only.
        sensor_origin_m: ``(3,)`` the LiDAR's origin in the vehicle frame, metres, used when
            :meth:`update` gets none.
        precision: ``"32"`` or ``"bf16"`` (networks under bf16 autocast; only where the CPU
            computes bf16 natively, else 32 with a warning).
        backend: ``"torch"`` (eager), ``"onnxruntime"`` (32 bits) or ``"openvino"`` (32 bits,
            or bf16 with ``precision="bf16"``): the networks exported once and run by that
            runtime, parity-checked against torch first (:mod:`dynocc.runtime.onnx`); the
            modules passed in are left as they are.
        gap_tolerance: a sweep more than this many periods (0.1 s) after the previous one
            counts as a gap.
        max_gap_s: a gap longer than this resets everything.
        max_speed_mps, max_yaw_rate_rad_s: ego motion between consecutive sweeps beyond these
            is a pose jump.
        observed_frames: the predictor's window of observed sweeps, from 2 to the number it
            was trained on (the default, None: that number, which is what ``evaluate``
            scores). Fewer frames are fewer recurrent steps. The forecast then differs from
            ``evaluate``'s: the README, *Online use*, has what each demo model loses. The
            module passed in is left as it is.
    """

    def __init__(
        self,
        params: RepresentationParams,
        segmenter: SegmenterModule | None = None,
        predictor: PredictorModule | None = None,
        sensor_origin_m=(0.0, 0.0, 0.0),
        precision: str = "32",
        backend: str = "torch",
        gap_tolerance: float = 1.5,
        max_gap_s: float = 1.0,
        max_speed_mps: float = 60.0,
        max_yaw_rate_rad_s: float = 3.0,
        observed_frames: int | None = None,
    ) -> None:
        if precision not in PRECISIONS:
            raise ConfigError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        if not gap_tolerance >= 1.0:
            raise ConfigError(f"gap_tolerance must be >= 1 period, got {gap_tolerance}")
        for name, value in (
            ("max_gap_s", max_gap_s),
            ("max_speed_mps", max_speed_mps),
            ("max_yaw_rate_rad_s", max_yaw_rate_rad_s),
        ):
            if not value > 0:
                raise ConfigError(f"{name} must be > 0, got {value}")
        if backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if backend == "onnxruntime" and precision != "32":
            raise ConfigError(
                "backend=onnxruntime runs 32 bits: precision=bf16 needs torch or openvino"
            )
        if precision == "bf16" and not cpu_supports_bf16():
            log.warning("precision=bf16: this CPU has no native bf16; running in 32 bits")
            precision = "32"
        self.params = params
        self.spec = params.spec
        self.rgm_offsets = [int(k) for k in params.rgm_offsets]
        self.segmenter = segmenter.eval() if segmenter is not None else None
        self.predictor = predictor.eval() if predictor is not None else None
        self.precision = precision
        self.backend = backend
        self.sensor_origin_m = np.asarray(sensor_origin_m, np.float64).reshape(3)
        self.gap_tolerance = float(gap_tolerance)
        self.max_gap_s = float(max_gap_s)
        self.max_speed_mps = float(max_speed_mps)
        self.max_yaw_rate_rad_s = float(max_yaw_rate_rad_s)
        self._ego_mask = representation_ego_mask(params)
        self._segmenter_channels: list[int] = []
        if segmenter is not None:
            offsets = segmenter.hparams.get("rgm_offsets")
            if offsets is None:
                raise CheckpointError(
                    "the segmenter does not record its rgm_offsets (trained before "
                    "dynocc.runtime): re-run train_segmenter"
                )
            missing = [k for k in offsets if k not in self.rgm_offsets]
            if missing:
                raise ConfigError(
                    f"the segmenter reads RGM offsets {list(offsets)}, the representation "
                    f"makes {self.rgm_offsets}"
                )
            self._segmenter_channels = [self.rgm_offsets.index(int(k)) for k in offsets]
        self.observed = 0
        self.horizon = 0
        self.mask_source = None
        if predictor is not None:
            trained = int(predictor.hparams.observed)
            window = predictor.hparams.get("window")
            # A checkpoint written before the window was recorded: the paper's 5 + 15.
            self.horizon = int(window) - trained if window else DEFAULT_HORIZON
            if self.horizon < 1:
                raise CheckpointError(
                    f"the predictor's window {window} leaves no frame to predict after "
                    f"{trained} observed"
                )
            self.observed = trained
            if observed_frames is not None:
                integral = isinstance(observed_frames, numbers.Integral)
                if (
                    isinstance(observed_frames, bool)
                    or not integral
                    or not 2 <= observed_frames <= trained
                ):
                    raise ConfigError(
                        f"observed_frames must be an integer from 2 (the future poses "
                        f"extrapolate the last two) to the {trained} the predictor was "
                        f"trained on, got {observed_frames!r}"
                    )
                if observed_frames != trained:  # the families read it from the hparams
                    from dynocc.runtime.onnx import OnnxFamily

                    if isinstance(predictor.family, OnnxFamily):
                        raise ConfigError(
                            "observed_frames: this predictor's network is already exported "
                            f"for {trained} observed frames; pass its torch module"
                        )
                    self.observed = int(observed_frames)
                    self.predictor = copy.deepcopy(self.predictor)
                    self.predictor.hparams.observed = self.observed
                    # the copy's window is its observed frames and the same horizon
                    self.predictor.hparams.window = self.observed + self.horizon
            self.mask_source = predictor.hparams.get("mask_source")
            if self.mask_source == "gt":
                raise ConfigError(
                    "the predictor was trained on ground-truth masks, which a stream does not "
                    "have: use one trained on predicted masks (or none)"
                )
            if self.mask_source == "predicted" and segmenter is None:
                raise ConfigError("the predictor reads predicted masks: pass the segmenter")
        elif observed_frames is not None:
            raise ConfigError("observed_frames sets the predictor's window: there is no predictor")
        if backend != "torch":
            self._use_exported(backend)
        self.reset()

    def _use_exported(self, backend: str) -> None:
        from dynocc.runtime.onnx import OnnxFamily, OnnxSegmenterNetwork

        size, precision = self.spec.size, self.precision
        if self.segmenter is not None:
            self.segmenter = copy.deepcopy(self.segmenter)
            channels = 4 + len(self._segmenter_channels)
            self.segmenter.net = OnnxSegmenterNetwork(
                self.segmenter.net, channels, size, backend, precision
            )
        if self.predictor is not None:
            self.predictor = copy.deepcopy(self.predictor)
            self.predictor.family = OnnxFamily(
                self.predictor, self.observed + self.horizon, size, backend, precision
            )

    # -- construction from a pipeline's outputs

    @classmethod
    def from_checkpoints(
        cls,
        segmenter_checkpoint: Path | str | None,
        predictor_checkpoint: Path | str | None,
        representation: RepresentationParams | None = None,
        **kwargs,
    ) -> StreamingForecaster:
        """Load both checkpoints (safely: :func:`dynocc.lit.checkpoints.module_from_checkpoint`)
        and take the representation they record (they must agree); ``kwargs`` go to the
        constructor."""
        segmenter = predictor = None
        recorded: dict[str, RepresentationParams] = {}
        if segmenter_checkpoint is not None:
            segmenter = module_from_checkpoint(SegmenterModule, segmenter_checkpoint)
            if representation is None:
                recorded[str(segmenter_checkpoint)] = _representation_of(
                    segmenter, Path(segmenter_checkpoint)
                )
        if predictor_checkpoint is not None:
            predictor = module_from_checkpoint(PredictorModule, predictor_checkpoint)
            if representation is None:
                recorded[str(predictor_checkpoint)] = _representation_of(
                    predictor, Path(predictor_checkpoint)
                )
        if representation is None:
            if not recorded:
                raise ConfigError("no checkpoint given and no representation")
            (first_path, representation), *others = recorded.items()
            for path, other in others:
                if other != representation:
                    differing = [
                        key
                        for key in representation.__dataclass_fields__
                        if getattr(other, key) != getattr(representation, key)
                    ]
                    raise CheckpointError(
                        f"{path} and {first_path} were trained on different representations "
                        f"(differing: {', '.join(differing)})"
                    )
        return cls(representation, segmenter, predictor, **kwargs)

    @classmethod
    def from_run(
        cls,
        models_dir: Path | str = "models",
        predictor: str | None = "double_prong_predicted_ego",
        **kwargs,
    ) -> StreamingForecaster:
        """From a pipeline's model folder: ``<models_dir>/segmenter/best.ckpt`` and
        ``<models_dir>/predictor/<predictor>/mode2.ckpt`` (``predictor`` None: grids and
        masks only). A predictor that reads no mask runs without the segmenter if its
        checkpoint is missing."""
        models_dir = Path(models_dir)
        segmenter_path: Path | None = models_dir / "segmenter" / "best.ckpt"
        predictor_path = None
        if predictor is not None:
            predictor_path = models_dir / "predictor" / predictor / "mode2.ckpt"
            if not predictor_path.exists():
                available = sorted(
                    p.parent.name for p in (models_dir / "predictor").glob("*/mode2.ckpt")
                )
                raise ConfigError(
                    f"{predictor_path} does not exist (trained predictors under "
                    f"{models_dir}: {available or 'none'}): run `dvc repro` first"
                )
        if not segmenter_path.exists():
            if predictor is None:
                raise ConfigError(f"{segmenter_path} does not exist: run `dvc repro` first")
            segmenter_path = None  # the constructor refuses a mask-reading predictor
        return cls.from_checkpoints(segmenter_path, predictor_path, **kwargs)

    # -- state

    def reset(self) -> None:
        """Forget the stream: the next sweep is a first sweep."""
        self._filter = EvidentialFilter(
            self.spec,
            alpha=self.params.alpha,
            occupied_mass=self.params.occupied_mass,
            free_mass=self.params.free_mass,
        )
        self._restart_history()
        self._last_timestamp_us: int | None = None
        self._last_pose: np.ndarray | None = None

    def _restart_history(self) -> None:
        depth = max(self.rgm_offsets, default=0)
        self._history: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=max(depth, 1))
        # (masses (2, H, W) float32 as the store rounds them, mask (H, W) bool, pose (4, 4))
        self._window: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = deque(
            maxlen=max(self.observed, 1)
        )

    # -- one sweep

    def update(
        self,
        points,
        pose,
        timestamp_us: int,
        sensor_origin=None,
        planned_poses=None,
    ) -> ForecastRecord:
        """Process one sweep; never raises on bad input (see the module doc).

        Args:
            points: ``(N, 3)`` returns in the vehicle frame, metres (float32; other numeric
                dtypes are cast; extra columns are ignored).
            pose: ``(4, 4)`` world-from-vehicle pose of the sweep.
            timestamp_us: sweep time, microseconds, increasing.
            sensor_origin: ``(3,)`` LiDAR origin in the vehicle frame; None: the
                constructor's.
            planned_poses: optional ``(S, 4, 4)`` world-from-vehicle poses of the next ``S``
                sweeps (a planner's intent): a compensated predictor then warps its forecast
                with them (``future_pose_source="recorded"``) instead of extrapolating.
        """
        started = time.perf_counter()
        stamp, reason = _timestamp(timestamp_us)
        checked = reason or self._check_input(points, pose, stamp, sensor_origin, planned_poses)
        record = ForecastRecord(timestamp_us=stamp, rgm_offsets=list(self.rgm_offsets))
        if isinstance(checked, str):
            return self._rejected(record, checked, started)
        snapshot = self._snapshot()
        try:
            self._process(record, stamp, *checked)
        except Exception as error:  # noqa: BLE001 - one bad sweep must not end the stream
            self._restore(snapshot)
            record = ForecastRecord(timestamp_us=stamp, rgm_offsets=list(self.rgm_offsets))
            return self._rejected(
                record, f"processing failed ({type(error).__name__}: {error})", started
            )
        record.timings_ms["total"] = (time.perf_counter() - started) * 1e3
        return record

    def _rejected(self, record: ForecastRecord, reason: str, started: float) -> ForecastRecord:
        flags = record.flags
        flags.accepted, flags.reason = False, reason
        flags.window_frames = len(self._window) if self.predictor is not None else 0
        flags.rgm_valid = np.zeros(len(self.rgm_offsets), bool)
        log.warning("sweep at %s us rejected: %s", record.timestamp_us, reason)
        record.timings_ms = {
            **dict.fromkeys(STEPS, 0.0),
            "total": (time.perf_counter() - started) * 1e3,
        }
        return record

    def _snapshot(self) -> tuple:
        """Everything :meth:`_process` changes (arrays are replaced there, never mutated)."""
        f = self._filter
        return (
            f,
            (f.posterior, f.pose, f.sgm),
            list(self._history),
            list(self._window),
            self._last_timestamp_us,
            self._last_pose,
        )

    def _restore(self, snapshot: tuple) -> None:
        self._filter, (posterior, pose, sgm), history, window, stamp, last_pose = snapshot
        self._filter.posterior, self._filter.pose, self._filter.sgm = posterior, pose, sgm
        self._restart_history()
        self._history.extend(history)
        self._window.extend(window)
        self._last_timestamp_us, self._last_pose = stamp, last_pose

    def _process(self, record, stamp, points, pose, origin, planned, dropped, notes) -> None:
        """One accepted sweep: every grid, the mask and the forecast into ``record``."""
        timings = dict.fromkeys(STEPS, 0.0)
        flags = record.flags
        flags.dropped_points = dropped
        for note in notes:
            flags.warnings.append(note)
            log.warning(note)
        self._handle_discontinuity(pose, stamp, flags)
        record.pose = pose

        t = time.perf_counter()
        is_ground, is_obstacle = split_returns(points, self.params)
        timings["ground"] = time.perf_counter() - t
        t = time.perf_counter()
        sgm = frame_sgm(points, is_ground, is_obstacle, origin, self.params, self._ego_mask)
        timings["sgm"] = time.perf_counter() - t

        t = time.perf_counter()
        history = list(self._history)  # oldest first; history[-k] is k sweeps ago
        past = [history[-k] if k <= len(history) else None for k in self.rgm_offsets]
        rgm, rgm_valid = residual_grid_maps_at(
            sgm, pose, past, self.spec, self.params.rgm_tolerance_cells
        )
        self._history.append((sgm, pose))
        timings["rgm"] = time.perf_counter() - t

        t = time.perf_counter()
        eogm = self._filter.update(sgm, pose)
        timings["eogm"] = time.perf_counter() - t
        record.sgm, record.rgm, record.eogm = sgm, rgm, eogm
        flags.rgm_valid = rgm_valid

        mask = np.zeros(self.spec.shape, bool)
        if self.segmenter is not None:
            t = time.perf_counter()
            probability, mask = self._segment(sgm, rgm)
            record.dynamic_probability, record.dynamic_mask = probability, mask
            timings["segmenter"] = time.perf_counter() - t

        if self.predictor is not None:
            window_mask = mask if self.mask_source == "predicted" else np.zeros_like(mask)
            self._window.append(
                (masses_to_float16(eogm, axis=0).astype(np.float32), window_mask, pose)
            )
            flags.window_frames = len(self._window)
            if len(self._window) == self.observed:
                t = time.perf_counter()
                self._predict(record, planned)
                timings["predictor"] = time.perf_counter() - t
        self._last_timestamp_us, self._last_pose = stamp, pose
        record.timings_ms = {k: v * 1e3 for k, v in timings.items()}

    def _check_input(self, points, pose, stamp: int, sensor_origin, planned_poses):
        """``(points, pose, origin, planned, dropped, notes)`` cleaned, or a string saying why
        the sweep is rejected."""
        last = self._last_timestamp_us
        if last is not None and stamp <= last and last - stamp <= self.max_gap_s * 1e6:
            return f"timestamp {stamp} us does not follow the previous sweep's {last} us"
        try:
            pose = np.array(pose, dtype=np.float64)
            check_rigid(pose, "pose: ")
        except FrameError as error:
            return str(error)
        except Exception as error:  # noqa: BLE001 - anything that is not a 4 x 4 of numbers
            return f"pose: {type(error).__name__}: {error}"
        try:
            points = np.asarray(points)
        except Exception as error:  # noqa: BLE001
            return f"points: {type(error).__name__}: {error}"
        if not (
            np.issubdtype(points.dtype, np.integer)
            or np.issubdtype(points.dtype, np.floating)
            or points.dtype == bool
        ):
            return f"points have dtype {points.dtype}, expected a numeric (N, 3) array"
        if points.ndim != 2 or points.shape[1] < 3:
            return f"points have shape {points.shape}, expected (N, 3)"
        with np.errstate(over="ignore", invalid="ignore"):  # beyond float32: non-finite
            points = np.ascontiguousarray(points[:, :3], dtype=np.float32)
        finite = finite_rows(points)
        dropped = int(points.shape[0] - finite.sum())
        if dropped:
            points = points[finite]
        origin = self.sensor_origin_m if sensor_origin is None else sensor_origin
        try:
            origin = np.array(origin, dtype=np.float64).reshape(3)
        except Exception:  # noqa: BLE001
            return f"sensor_origin {sensor_origin!r} is not a (3,) vector"
        half = self.spec.half_extent_m
        if not (np.isfinite(origin).all() and np.abs(origin[:2]).max() < half):
            return (
                f"sensor_origin {origin.tolist()} m is not inside the grid (|x|, |y| < {half:.1f} m): "
                "it is the LiDAR in the vehicle frame"
            )
        if last is not None and 0 < stamp - last < PERIOD_US / self.gap_tolerance:
            return (
                f"sweep {(stamp - last) / 1e3:.1f} ms after the previous one: the models "
                f"expect one every {PERIOD_US / 1e3:.0f} ms (dropped)"
            )
        notes: list[str] = []
        planned = None
        if planned_poses is not None:
            planned, problem = self._planned(planned_poses)
            if problem:
                notes.append(f"planned_poses ignored ({problem}): constant velocity instead")
        return points, pose, origin, planned, dropped, notes

    def _planned(self, planned_poses) -> tuple[np.ndarray | None, str | None]:
        try:
            planned = np.array(planned_poses, dtype=np.float64)
        except Exception as error:  # noqa: BLE001
            return None, f"{type(error).__name__}: {error}"
        if planned.ndim != 3 or planned.shape[1:] != (4, 4) or len(planned) < self.horizon:
            return None, f"shape {planned.shape}, expected ({self.horizon}, 4, 4)"
        try:
            for n, planned_pose in enumerate(planned[: self.horizon]):
                check_rigid(planned_pose, f"planned_poses[{n}]: ")
        except FrameError as error:
            return None, str(error)
        return planned[: self.horizon], None

    def _handle_discontinuity(self, pose: np.ndarray, timestamp_us: int, flags: StreamFlags):
        """Gaps and pose jumps against the previous accepted sweep (see the module doc)."""
        if self._last_timestamp_us is None:
            return
        elapsed_s = (timestamp_us - self._last_timestamp_us) / 1e6
        if elapsed_s < 0:  # far back (a near step back is rejected): a new clock
            self._reset_with(flags, f"timestamp went back {-elapsed_s:.2f} s (a new clock?): reset")
            return
        missing = max(int(round(elapsed_s * 1e6 / PERIOD_US)) - 1, 0)
        if elapsed_s > self.max_gap_s:
            self._reset_with(flags, f"{elapsed_s:.2f} s since the previous sweep: reset")
            flags.gap_frames = missing
            return
        motion = relative_se2(self._last_pose, pose)
        distance = float(np.hypot(motion[0, 2], motion[1, 2]))
        yaw = abs(math.atan2(motion[1, 0], motion[0, 0]))
        if distance > self.max_speed_mps * elapsed_s or yaw > self.max_yaw_rate_rad_s * elapsed_s:
            self._reset_with(
                flags,
                f"pose jump of {distance:.2f} m and {math.degrees(yaw):.1f} deg in "
                f"{elapsed_s:.3f} s (relocalised?): reset",
            )
            return
        if elapsed_s * 1e6 > self.gap_tolerance * PERIOD_US:
            flags.gap_frames = missing
            self._filter.age(missing)
            self._restart_history()
            message = (
                f"{missing} sweep(s) missing ({elapsed_s:.3f} s since the previous one): "
                "RGM history and forecast window restart"
            )
            flags.warnings.append(message)
            log.warning(message)

    def _reset_with(self, flags: StreamFlags, message: str) -> None:
        self.reset()
        flags.reset = True
        flags.warnings.append(message)
        log.warning(message)

    @property
    def _torch_bf16(self) -> bool:
        return self.precision == "bf16" and self.backend == "torch"

    def _autocast(self):
        return _network_context(self._torch_bf16)

    def _segment(self, sgm: np.ndarray, rgm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        inputs = torch.from_numpy(encode_input(sgm, rgm[self._segmenter_channels])[None])
        with torch.inference_mode(), self._autocast():
            out = self.segmenter.predict_step(inputs, 0)
        return out["probability"][0].float().numpy(), out["mask"][0].numpy()

    def _predict(self, record: ForecastRecord, planned: np.ndarray | None) -> None:
        masses, masks, poses = (np.stack(x) for x in zip(*self._window))
        k, steps = self.observed, self.horizon
        if planned is not None:
            window_poses = np.concatenate([poses, planned])
            source = "recorded"
        else:  # only the observed poses are read
            window_poses = constant_velocity_poses(
                np.concatenate([poses, np.repeat(poses[-1:], steps, axis=0)]), k
            )
            source = "constant_velocity"

        def padded(frames: np.ndarray) -> torch.Tensor:  # (1, k + steps, ...): zero future
            window = np.zeros((k + steps, *frames.shape[1:]), np.float32)
            window[:k] = frames
            return torch.from_numpy(window)[None]

        batch = {
            "masses": padded(masses),
            "mask": padded(masks[:, None]),
            "poses": torch.from_numpy(window_poses)[None],
        }
        if self.predictor.compensated:
            # The network's inputs in the current vehicle frame: only the observed frames are
            # read, so only they are warped (what the dataset's fixed_* tensors hold).
            res = float(self.predictor.hparams.resolution_m)
            fixed = window_in_reference_frame(
                batch["masses"][:, :k],
                {"mask": batch["mask"][:, :k]},
                batch["poses"][:, :k],
                k - 1,
                res,
                torch.from_numpy(self._ego_mask),
            )
            for key in ("masses", "mask", "footprint"):
                value = fixed[key]
                window = value.new_zeros((1, k + steps, *value.shape[2:]))
                window[:, :k] = value
                batch[f"fixed_{key}"] = window
            batch["fixed_true_mask"] = torch.zeros_like(batch["fixed_mask"])
        predictor, compensated = self.predictor, self.predictor.compensated
        with torch.inference_mode(), self._autocast():
            own, current, used = predictor.forecast(
                batch, pose_source=source, in_own_frames=not compensated
            )
        if compensated:  # the warp into each future frame waits until it is asked for
            # its own copies: the record's arrays may be changed in place before it is read,
            # and a view of the window would keep all of it alive
            inputs = (current.clone(), batch["masses"][:, k - 1].clone(), used.clone())
            bf16 = self._torch_bf16

            def make_own_frames() -> np.ndarray:  # the record keeps no forecaster
                with torch.inference_mode(), _network_context(bf16):
                    return predictor.own_frames(*inputs)[0].float().numpy()

            record._make_own_frames = make_own_frames
        else:
            record._own_frames = own[0].float().numpy()
        record.future = current[0].float().numpy()
        record.future_poses = used[0, k:].numpy()
        record.future_pose_source = source


__all__ = [
    "BACKENDS",
    "PERIOD_US",
    "STEPS",
    "ForecastRecord",
    "StreamFlags",
    "StreamingForecaster",
]
