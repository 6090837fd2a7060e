"""What :meth:`dynocc.runtime.StreamingForecaster.update` returns for one sweep: the grids,
the mask, the forecast and the timings (:class:`ForecastRecord`), and what happened to the
sweep (:class:`StreamFlags`).

Units and frames: poses ``(4, 4)`` world-from-vehicle; timestamps in microseconds; every grid
in the sweep's vehicle frame, :mod:`dynocc.grids` convention (row ``u = (half - x) / res``,
column ``v = (half - y) / res``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

#: The per-sweep steps :attr:`ForecastRecord.timings_ms` reports (and ``total``).
STEPS = ("ground", "sgm", "rgm", "eogm", "segmenter", "predictor")
PERIOD_US = 100_000  # 10 Hz, the sweep rate every model here was trained at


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


__all__ = ["PERIOD_US", "STEPS", "ForecastRecord", "StreamFlags"]
