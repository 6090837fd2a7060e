"""The checks :meth:`dynocc.runtime.StreamingForecaster.update` runs on one sweep: its
inputs (:func:`check_sweep`), and its time and pose against the previous accepted sweep
(:func:`discontinuity`), under the stream's :class:`StreamLimits`.

Each input check returns ``(value, None)`` with the value cleaned, or ``(None, why not)``: a
sweep with a bad timestamp, pose, points array or sensor origin, or one that does not follow
the previous sweep, is rejected with that reason (bad planned poses are only ignored). What
the stream does about a gap, a new clock or a pose jump is :mod:`dynocc.runtime.stream`'s.

Units and frames: points ``(N, 3)`` in the vehicle frame, metres; poses ``(4, 4)``
world-from-vehicle; timestamps in microseconds.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from dynocc.data.frame import check_rigid
from dynocc.errors import ConfigError, FrameError
from dynocc.grids.ground import finite_rows
from dynocc.grids.warp import relative_se2
from dynocc.runtime.records import PERIOD_US


@dataclass(frozen=True)
class StreamLimits:
    """When a sweep is a gap, a reset or a pose jump, or comes too early.

    Attributes:
        gap_tolerance: a sweep more than this many periods (0.1 s) after the previous one
            counts as a gap; one less than ``1 / gap_tolerance`` periods after it is too
            early.
        max_gap_s: a gap longer than this, seconds, resets everything.
        max_speed_mps, max_yaw_rate_rad_s: ego motion between consecutive sweeps beyond
            these (metres and radians per second) is a pose jump.
    """

    gap_tolerance: float = 1.5
    max_gap_s: float = 1.0
    max_speed_mps: float = 60.0
    max_yaw_rate_rad_s: float = 3.0

    def __post_init__(self) -> None:
        if not self.gap_tolerance >= 1.0:
            raise ConfigError(f"gap_tolerance must be >= 1 period, got {self.gap_tolerance}")
        for name in ("max_gap_s", "max_speed_mps", "max_yaw_rate_rad_s"):
            value = getattr(self, name)
            if not value > 0:
                raise ConfigError(f"{name} must be > 0, got {value}")
        for name in ("gap_tolerance", "max_gap_s", "max_speed_mps", "max_yaw_rate_rad_s"):
            object.__setattr__(self, name, float(getattr(self, name)))


class SweepInput(NamedTuple):
    """One sweep's inputs, cleaned by :func:`check_sweep`."""

    points: np.ndarray  # (N, 3) float32, metres, vehicle frame, finite
    pose: np.ndarray  # (4, 4) float64 world-from-vehicle
    origin: np.ndarray  # (3,) float64 the LiDAR in the vehicle frame, metres
    planned: np.ndarray | None  # (horizon, 4, 4) float64 world-from-vehicle, or None
    dropped: int  # non-finite returns removed
    notes: list[str]  # warnings about the inputs (planned poses ignored)


class Discontinuity(NamedTuple):
    """What lies between the previous accepted sweep and this one."""

    reset: bool  # everything resets (a new clock, a long gap, a pose jump); else a gap
    gap_frames: int  # sweeps missing in between (0 for a new clock and a pose jump)
    message: str


def parse_timestamp(value) -> tuple[int | None, str | None]:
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


def check_pose(pose) -> tuple[np.ndarray | None, str | None]:
    """``((4, 4) float64 pose, None)``: a finite rigid world-from-vehicle transform; else
    ``(None, why not)``."""
    try:
        pose = np.array(pose, dtype=np.float64)
        check_rigid(pose, "pose: ")
    except FrameError as error:
        return None, str(error)
    except Exception as error:  # noqa: BLE001 - anything that is not a 4 x 4 of numbers
        return None, f"pose: {type(error).__name__}: {error}"
    return pose, None


def check_points(points) -> tuple[tuple[np.ndarray, int] | None, str | None]:
    """``((points, dropped), None)``: the first three columns of a numeric ``(N, C >= 3)``
    array as C-contiguous ``(M, 3)`` float32, metres, without its ``dropped = N - M``
    non-finite rows (values beyond float32 count as non-finite); else ``(None, why not)``."""
    try:
        points = np.asarray(points)
    except Exception as error:  # noqa: BLE001
        return None, f"points: {type(error).__name__}: {error}"
    if not (
        np.issubdtype(points.dtype, np.integer)
        or np.issubdtype(points.dtype, np.floating)
        or points.dtype == bool
    ):
        return None, f"points have dtype {points.dtype}, expected a numeric (N, 3) array"
    if points.ndim != 2 or points.shape[1] < 3:
        return None, f"points have shape {points.shape}, expected (N, 3)"
    with np.errstate(over="ignore", invalid="ignore"):  # beyond float32: non-finite
        points = np.ascontiguousarray(points[:, :3], dtype=np.float32)
    finite = finite_rows(points)
    dropped = int(points.shape[0] - finite.sum())
    if dropped:
        points = points[finite]
    return (points, dropped), None


def check_sensor_origin(
    sensor_origin, default: np.ndarray, half_extent_m: float
) -> tuple[np.ndarray | None, str | None]:
    """``((3,) float64 origin, None)``: ``sensor_origin`` (``default`` when None), the
    LiDAR in the vehicle frame, metres, finite and inside the grid (``|x|, |y| <
    half_extent_m``); else ``(None, why not)``."""
    origin = default if sensor_origin is None else sensor_origin
    try:
        origin = np.array(origin, dtype=np.float64).reshape(3)
    except Exception:  # noqa: BLE001
        return None, f"sensor_origin {sensor_origin!r} is not a (3,) vector"
    half = half_extent_m
    if not (np.isfinite(origin).all() and np.abs(origin[:2]).max() < half):
        return None, (
            f"sensor_origin {origin.tolist()} m is not inside the grid (|x|, |y| < {half:.1f} m): "
            "it is the LiDAR in the vehicle frame"
        )
    return origin, None


def check_planned_poses(planned_poses, horizon: int) -> tuple[np.ndarray | None, str | None]:
    """``((horizon, 4, 4) float64, None)``: the first ``horizon`` of a planner's
    world-from-vehicle poses of the next sweeps, each a finite rigid transform; else
    ``(None, why not)``."""
    try:
        planned = np.array(planned_poses, dtype=np.float64)
    except Exception as error:  # noqa: BLE001
        return None, f"{type(error).__name__}: {error}"
    if planned.ndim != 3 or planned.shape[1:] != (4, 4) or len(planned) < horizon:
        return None, f"shape {planned.shape}, expected ({horizon}, 4, 4)"
    try:
        for n, planned_pose in enumerate(planned[:horizon]):
            check_rigid(planned_pose, f"planned_poses[{n}]: ")
    except FrameError as error:
        return None, str(error)
    return planned[:horizon], None


def check_sweep(
    points,
    pose,
    stamp: int,
    sensor_origin,
    planned_poses,
    *,
    previous_us: int | None,
    limits: StreamLimits,
    default_origin: np.ndarray,
    half_extent_m: float,
    horizon: int,
) -> SweepInput | str:
    """The sweep's inputs cleaned, or a string saying why the sweep is rejected: a timestamp
    ``stamp`` (microseconds) that does not follow ``previous_us`` (the previous accepted
    sweep's; a step back by more than ``limits.max_gap_s`` is a new clock, accepted), a bad
    pose, points or sensor origin (``default_origin`` when None), or a sweep too early.
    ``half_extent_m``: the grid's; ``horizon``: the sweeps the planned poses must cover."""
    last = previous_us
    if last is not None and stamp <= last and last - stamp <= limits.max_gap_s * 1e6:
        return f"timestamp {stamp} us does not follow the previous sweep's {last} us"
    pose, problem = check_pose(pose)
    if problem:
        return problem
    cleaned, problem = check_points(points)
    if problem:
        return problem
    points, dropped = cleaned
    origin, problem = check_sensor_origin(sensor_origin, default_origin, half_extent_m)
    if problem:
        return problem
    if last is not None and 0 < stamp - last < PERIOD_US / limits.gap_tolerance:
        return (
            f"sweep {(stamp - last) / 1e3:.1f} ms after the previous one: the models "
            f"expect one every {PERIOD_US / 1e3:.0f} ms (dropped)"
        )
    notes: list[str] = []
    planned = None
    if planned_poses is not None:
        planned, problem = check_planned_poses(planned_poses, horizon)
        if problem:
            notes.append(f"planned_poses ignored ({problem}): constant velocity instead")
    return SweepInput(points, pose, origin, planned, dropped, notes)


def discontinuity(
    previous_us: int,
    previous_pose: np.ndarray,
    stamp: int,
    pose: np.ndarray,
    limits: StreamLimits,
) -> Discontinuity | None:
    """A new clock (far back in time), a gap longer than ``limits.max_gap_s``, a pose jump
    or a gap of missing sweeps between the previous accepted sweep (``previous_us``,
    ``previous_pose``) and an accepted sweep at ``stamp`` (microseconds) with ``pose``
    (``(4, 4)`` world-from-vehicle); None when it follows on."""
    elapsed_s = (stamp - previous_us) / 1e6
    if elapsed_s < 0:  # far back (a near step back is rejected): a new clock
        return Discontinuity(
            True, 0, f"timestamp went back {-elapsed_s:.2f} s (a new clock?): reset"
        )
    missing = max(int(round(elapsed_s * 1e6 / PERIOD_US)) - 1, 0)
    if elapsed_s > limits.max_gap_s:
        return Discontinuity(True, missing, f"{elapsed_s:.2f} s since the previous sweep: reset")
    motion = relative_se2(previous_pose, pose)
    distance = float(np.hypot(motion[0, 2], motion[1, 2]))
    yaw = abs(math.atan2(motion[1, 0], motion[0, 0]))
    if distance > limits.max_speed_mps * elapsed_s or yaw > limits.max_yaw_rate_rad_s * elapsed_s:
        message = (
            f"pose jump of {distance:.2f} m and {math.degrees(yaw):.1f} deg in "
            f"{elapsed_s:.3f} s (relocalised?): reset"
        )
        return Discontinuity(True, 0, message)
    if elapsed_s * 1e6 > limits.gap_tolerance * PERIOD_US:
        message = (
            f"{missing} sweep(s) missing ({elapsed_s:.3f} s since the previous one): "
            "RGM history and forecast window restart"
        )
        return Discontinuity(False, missing, message)
    return None


__all__ = [
    "Discontinuity",
    "StreamLimits",
    "SweepInput",
    "check_planned_poses",
    "check_points",
    "check_pose",
    "check_sensor_origin",
    "check_sweep",
    "discontinuity",
    "parse_timestamp",
]
