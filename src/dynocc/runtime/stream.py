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
float32 rounding) and ``evaluate``'s predictions (``tests/test_runtime.py``). This module
holds the stream's state and what a sweep does to it; :mod:`.sweep_checks` checks a sweep,
:mod:`.prediction` runs the networks (:mod:`.backends`: on which runtime), :mod:`.records`
holds what :meth:`StreamingForecaster.update` returns.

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

import logging
import time
from collections import deque
from pathlib import Path

import numpy as np

from dynocc.errors import ConfigError
from dynocc.grids.evidential import EvidentialFilter
from dynocc.grids.rgm import residual_grid_maps_at
from dynocc.lit.predictor import PredictorModule
from dynocc.lit.segmenter import SegmenterModule
from dynocc.representations import (
    RepresentationParams,
    frame_sgm,
    representation_ego_mask,
    split_returns,
)
from dynocc.runtime.backends import check_precision, exported_modules, runtime_precision
from dynocc.runtime.checkpoint_loading import load_stream_modules, run_checkpoints
from dynocc.runtime.prediction import forecast_window, predictor_window, segment, segmenter_channels
from dynocc.runtime.records import STEPS, ForecastRecord, StreamFlags
from dynocc.runtime.sweep_checks import StreamLimits, check_sweep, discontinuity, parse_timestamp
from dynocc.store.grids import masses_to_float16

log = logging.getLogger(__name__)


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
            runtime, parity-checked against torch first (:mod:`dynocc.runtime.backends`); the
            modules passed in are left as they are.
        gap_tolerance: a sweep more than this many periods (0.1 s) after the previous one
            counts as a gap.
        max_gap_s: a gap longer than this resets everything.
        max_speed_mps, max_yaw_rate_rad_s: ego motion between consecutive sweeps beyond these
            is a pose jump.
        observed_frames: the predictor's window of observed sweeps, from 2 to the number it
            was trained on (the default, None: that number, which is what ``evaluate``
            scores). Fewer frames are fewer recurrent steps. The forecast then differs from
            ``evaluate``'s: ``reports/latency.md`` has what each demo model loses. The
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
        check_precision(precision)
        limits = StreamLimits(gap_tolerance, max_gap_s, max_speed_mps, max_yaw_rate_rad_s)
        precision = runtime_precision(precision, backend)
        self.params = params
        self.spec = params.spec
        self.rgm_offsets = [int(k) for k in params.rgm_offsets]
        self.segmenter = segmenter.eval() if segmenter is not None else None
        self.predictor = predictor.eval() if predictor is not None else None
        self.precision = precision
        self.backend = backend
        self.sensor_origin_m = np.asarray(sensor_origin_m, np.float64).reshape(3)
        self.limits = limits
        self._ego_mask = representation_ego_mask(params)
        self._segmenter_channels: list[int] = []
        if segmenter is not None:
            self._segmenter_channels = segmenter_channels(segmenter, self.rgm_offsets)
        self.observed = 0
        self.horizon = 0
        self.mask_source = None
        if predictor is not None:
            self.predictor, self.observed, self.horizon, self.mask_source = predictor_window(
                self.predictor, observed_frames, segmenter is not None
            )
        elif observed_frames is not None:
            raise ConfigError("observed_frames sets the predictor's window: there is no predictor")
        if backend != "torch":
            self.segmenter, self.predictor = exported_modules(
                self.segmenter,
                self.predictor,
                len(self._segmenter_channels),
                self.observed + self.horizon,
                self.spec.size,
                backend,
                self.precision,
            )
        self.reset()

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
        representation, segmenter, predictor = load_stream_modules(
            segmenter_checkpoint, predictor_checkpoint, representation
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
        segmenter_path, predictor_path = run_checkpoints(models_dir, predictor)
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
        stamp, reason = parse_timestamp(timestamp_us)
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
        """:func:`dynocc.runtime.sweep_checks.check_sweep` against the previous sweep."""
        return check_sweep(
            points,
            pose,
            stamp,
            sensor_origin,
            planned_poses,
            previous_us=self._last_timestamp_us,
            limits=self.limits,
            default_origin=self.sensor_origin_m,
            half_extent_m=self.spec.half_extent_m,
            horizon=self.horizon,
        )

    def _handle_discontinuity(self, pose: np.ndarray, timestamp_us: int, flags: StreamFlags):
        """Gaps and pose jumps against the previous accepted sweep (see the module doc)."""
        if self._last_timestamp_us is None:
            return
        found = discontinuity(
            self._last_timestamp_us, self._last_pose, timestamp_us, pose, self.limits
        )
        if found is None:
            return
        if found.reset:
            self.reset()
            flags.reset = True
        else:  # the eOGM ages once per missing sweep; RGMs and the window count frames
            self._filter.age(found.gap_frames)
            self._restart_history()
        flags.gap_frames = found.gap_frames
        flags.warnings.append(found.message)
        log.warning(found.message)

    @property
    def _torch_bf16(self) -> bool:
        return self.precision == "bf16" and self.backend == "torch"

    def _segment(self, sgm: np.ndarray, rgm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return segment(self.segmenter, sgm, rgm, self._segmenter_channels, self._torch_bf16)

    def _predict(self, record: ForecastRecord, planned: np.ndarray | None) -> None:
        forecast_window(
            record,
            self.predictor,
            self._window,
            planned,
            self.horizon,
            self._ego_mask,
            self._torch_bf16,
        )


__all__ = ["StreamingForecaster"]
