"""The one frame record every data source produces.

Frames and units
----------------
* Vehicle frame: x forward, y left, z up, metres; origin on the ground below the middle
  of the rear axle (the Waymo convention). ``Frame.points`` and ``Frame.boxes`` live here.
* World frame: any fixed frame of the segment; ``Frame.pose`` maps vehicle to world
  (``p_world = pose[:3, :3] @ p_vehicle + pose[:3, 3]``).

Nothing downstream of ``dynocc.data`` knows which source a frame came from.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from dynocc.errors import FrameError, SourceError


class ObjectClass(IntEnum):
    """Object classes, numbered as Waymo's ``LiDARBoxComponent.type``."""

    UNKNOWN = 0
    VEHICLE = 1
    PEDESTRIAN = 2
    SIGN = 3
    CYCLIST = 4


class Surface(IntEnum):
    """Ground surface a return lies on (``Frame.surface``); ``NONE`` for non-ground returns.

    ``SIDEWALK`` covers sidewalks and curbs: curb faces and tops, raised medians and traffic
    islands, driveway ramps and curb cuts. ``TERRAIN`` is the ground beyond the sidewalk.
    """

    NONE = 0
    ROAD = 1
    SIDEWALK = 2
    TERRAIN = 3


@dataclass
class Boxes:
    """3D boxes of one frame, in that frame's vehicle frame.

    Attributes:
        center: ``(M, 3)`` float64, box centre, metres.
        size: ``(M, 3)`` float64, (length along heading, width, height), metres.
        heading: ``(M,)`` float64, yaw of the box's length axis about z, radians.
        class_id: ``(M,)`` int8, an :class:`ObjectClass` value.
        track_id: ``(M,)`` int64, identity of the object across the frames of a segment.
        velocity: ``(M, 3)`` float64, velocity over ground (ego motion removed) expressed in
            the vehicle-frame axes, m/s; NaN where the source does not know it.
    """

    center: np.ndarray
    size: np.ndarray
    heading: np.ndarray
    class_id: np.ndarray
    track_id: np.ndarray
    velocity: np.ndarray

    @staticmethod
    def empty() -> Boxes:
        return Boxes(
            center=np.zeros((0, 3)),
            size=np.zeros((0, 3)),
            heading=np.zeros(0),
            class_id=np.zeros(0, np.int8),
            track_id=np.zeros(0, np.int64),
            velocity=np.zeros((0, 3)),
        )

    def __len__(self) -> int:
        return int(self.center.shape[0])

    def validate(self, where: str = "") -> None:
        m = len(self)
        expected = {
            "center": (m, 3),
            "size": (m, 3),
            "heading": (m,),
            "class_id": (m,),
            "track_id": (m,),
            "velocity": (m, 3),
        }
        for name, shape in expected.items():
            value = getattr(self, name)
            if value.shape != shape:
                raise FrameError(f"{where}boxes.{name} has shape {value.shape}, expected {shape}")


@dataclass
class Frame:
    """One LiDAR sweep with its pose and labels.

    Attributes:
        timestamp_us: sweep time, microseconds.
        points: ``(N, 3)`` float32, returns in the vehicle frame, metres.
        pose: ``(4, 4)`` float64, world-from-vehicle rigid transform.
        sensor_origin: ``(3,)`` float64, LiDAR origin in the vehicle frame, metres.
        boxes: labelled objects (may be empty).
        intensity: optional ``(N,)`` float32 return intensity (source units).
        ground: optional ``(N,)`` bool, True for returns on the ground surface.
        track_id: optional ``(N,)`` int64, track of the object hit, -1 for none.
        moving: optional ``(N,)`` bool, True for returns on a moving object.
        surface: optional ``(N,)`` int8, the :class:`Surface` of each return (``NONE`` where
            it is not ground; where both exist, ``ground == (surface != Surface.NONE)``).
    """

    timestamp_us: int
    points: np.ndarray
    pose: np.ndarray
    sensor_origin: np.ndarray
    boxes: Boxes = field(default_factory=Boxes.empty)
    intensity: np.ndarray | None = None
    ground: np.ndarray | None = None
    track_id: np.ndarray | None = None
    moving: np.ndarray | None = None
    surface: np.ndarray | None = None

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    def validate(self, where: str = "") -> None:
        """Raise :class:`FrameError` naming ``where`` if the record breaks its contract."""
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise FrameError(f"{where}points have shape {self.points.shape}, expected (N, 3)")
        n = self.num_points
        for name in ("intensity", "ground", "track_id", "moving", "surface"):
            value = getattr(self, name)
            if value is not None and value.shape != (n,):
                raise FrameError(f"{where}{name} has shape {value.shape}, expected ({n},)")
        if self.sensor_origin.shape != (3,):
            raise FrameError(f"{where}sensor_origin has shape {self.sensor_origin.shape}")
        check_rigid(self.pose, where)
        self.boxes.validate(where)


def check_rigid(pose: np.ndarray, where: str = "", tol: float = 1e-4) -> None:
    """Raise :class:`FrameError` unless ``pose`` is a finite 4x4 rigid transform."""
    if pose is None:
        raise FrameError(f"{where}pose is missing")
    if pose.shape != (4, 4):
        raise FrameError(f"{where}pose has shape {pose.shape}, expected (4, 4)")
    if not np.all(np.isfinite(pose)):
        raise FrameError(f"{where}pose has non-finite entries")
    rotation = pose[:3, :3]
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=tol) or np.linalg.det(rotation) < 0:
        raise FrameError(f"{where}pose is not a rigid transform (rotation is not orthonormal)")
    if not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0], atol=tol):
        raise FrameError(f"{where}pose has last row {pose[3]}, expected [0, 0, 0, 1]")


@dataclass
class Segment:
    """A named, time-ordered sequence of frames from one drive.

    ``frames`` is a zero-argument callable returning a fresh iterator, so a segment can be
    streamed more than once without holding every sweep in memory.
    """

    name: str
    source: str
    num_frames: int
    frames: Callable[[], Iterator[Frame]]

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()

    def frame(self, index: int) -> Frame:
        """Frame ``index`` (clamped to the last frame), streaming up to it."""
        index = max(0, min(index, self.num_frames - 1))
        for k, frame in enumerate(self):
            if k == index:
                return frame
        raise IndexError(f"segment {self.name} has no frame {index}")


class _Unreadable:
    """Frames of a segment that failed to open: raise its error when iterated."""

    def __init__(self, error: Exception, has_dynamic_labels: bool):
        self.error_type = (
            type(error) if isinstance(error, (FrameError, SourceError)) else SourceError
        )
        self.message = str(error)
        self.has_dynamic_labels = has_dynamic_labels

    def __call__(self) -> Iterator[Frame]:
        raise self.error_type(self.message)
        yield  # pragma: no cover


def unreadable_segment(
    name: str, source: str, error: Exception, has_dynamic_labels: bool = True
) -> Segment:
    """An empty segment standing for one that cannot be opened: iterating it raises
    ``error`` again, so a stage reports the segment by name and goes on with the others."""
    return Segment(
        name=name, source=source, num_frames=0, frames=_Unreadable(error, has_dynamic_labels)
    )
