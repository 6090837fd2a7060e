"""The frame archive: any source's segment stored as one ``.npz`` of concatenated frames.

The ``simulate`` stage writes simulated segments in this format and the ``sim`` source reads
them back, so the preprocessing stage sees recorded data exactly as it would see a real
dataset. Points are stored as int16 multiples of ``POINT_QUANTUM_M`` (5 mm, far below the
sensor's 2 cm range noise) when they fit, which makes an archive about half the size of
float32; otherwise as float32.

Layout (P points, B boxes over all T frames of the segment):
    name, source            0-d str
    timestamps_us           (T,) int64
    poses                   (T, 4, 4) float64, world from vehicle
    sensor_origins          (T, 3) float64, vehicle frame
    point_offsets           (T + 1,) int64, frame t owns points[point_offsets[t]:point_offsets[t+1]]
    points_q | points       (P, 3) int16 (x POINT_QUANTUM_M) | float32, vehicle frame, metres
    intensity, ground, track_id, moving, surface   (P,) optional per-point fields
    box_offsets             (T + 1,) int64
    box_center, box_size, box_heading, box_class, box_track, box_velocity
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dynocc import io
from dynocc.data.frame import Boxes, Frame, Segment
from dynocc.errors import ArchiveError

POINT_QUANTUM_M = 0.005
_INT16_LIMIT_M = POINT_QUANTUM_M * 32767
_OPTIONAL_POINT_FIELDS = ("intensity", "ground", "track_id", "moving", "surface")
_BOX_FIELDS = {
    "box_center": "center",
    "box_size": "size",
    "box_heading": "heading",
    "box_class": "class_id",
    "box_track": "track_id",
    "box_velocity": "velocity",
}


def write_segment(segment: Segment, path: Path | str, attrs: dict | None = None) -> None:
    """Write every frame of ``segment`` into ``path`` atomically.

    ``attrs`` is stored as JSON beside the arrays (producer fingerprint, statistics) and
    read back with :func:`read_attrs`.
    """
    frames = list(segment)
    if not frames:
        raise ArchiveError(f"segment {segment.name}: no frames to archive")
    for index, frame in enumerate(frames):
        frame.validate(where=f"segment {segment.name}, frame {index}: ")
    points = np.concatenate([f.points for f in frames]).astype(np.float32, copy=False)
    arrays: dict[str, np.ndarray] = {
        "name": np.array(segment.name),
        "source": np.array(segment.source),
        "attrs_json": np.array(json.dumps(attrs or {})),
        "timestamps_us": np.array([f.timestamp_us for f in frames], np.int64),
        "poses": np.stack([f.pose for f in frames]).astype(np.float64),
        "sensor_origins": np.stack([f.sensor_origin for f in frames]).astype(np.float64),
        "point_offsets": np.concatenate([[0], np.cumsum([f.num_points for f in frames])]),
        "box_offsets": np.concatenate([[0], np.cumsum([len(f.boxes) for f in frames])]),
    }
    if points.size == 0 or np.abs(points).max() < _INT16_LIMIT_M:
        arrays["points_q"] = np.round(points / POINT_QUANTUM_M).astype(np.int16)
    else:
        arrays["points"] = points
    for field in _OPTIONAL_POINT_FIELDS:
        values = [getattr(f, field) for f in frames]
        if all(v is not None for v in values):
            arrays[field] = np.concatenate(values)
    if (
        "track_id" in arrays
        and arrays["track_id"].size
        and np.abs(arrays["track_id"]).max() < 2**31
    ):
        arrays["track_id"] = arrays["track_id"].astype(np.int32)
    for key, attr in _BOX_FIELDS.items():
        arrays[key] = np.concatenate([getattr(f.boxes, attr) for f in frames])
    io.save_npz(path, **arrays)


def read_segment(path: Path | str) -> Segment:
    """Open an archived segment; frames are decoded lazily when iterated. An archive that
    cannot be opened raises :class:`ArchiveError` naming it."""
    path = Path(path)
    head = io.read_npz(path, ArchiveError, "archive", keys=("name", "source", "timestamps_us"))
    return Segment(
        name=str(head["name"]),
        source=str(head["source"]),
        num_frames=int(head["timestamps_us"].shape[0]),
        frames=_ArchiveFrames(path),
    )


class _ArchiveFrames:
    """Picklable frame factory of an archived segment (segments travel to worker processes)."""

    def __init__(self, path: Path):
        self.path = path

    def __call__(self) -> Iterator[Frame]:
        yield from _decode_frames(io.read_npz(self.path, ArchiveError, "archive"), self.path)


def _decode_frames(data: dict[str, np.ndarray], path: Path) -> Iterator[Frame]:
    if "points_q" in data:
        points = data["points_q"].astype(np.float32) * np.float32(POINT_QUANTUM_M)
    elif "points" in data:
        points = data["points"]
    else:
        raise ArchiveError(f"archive {path} has no field 'points' or 'points_q'")
    point_offsets = data["point_offsets"]
    box_offsets = data["box_offsets"]
    num_frames = data["timestamps_us"].shape[0]
    if point_offsets.shape != (num_frames + 1,) or point_offsets[-1] != points.shape[0]:
        raise ArchiveError(f"archive {path}: field 'point_offsets' does not match 'points'")
    for index in range(num_frames):
        p0, p1 = point_offsets[index], point_offsets[index + 1]
        b0, b1 = box_offsets[index], box_offsets[index + 1]
        boxes = Boxes(**{attr: data[key][b0:b1] for key, attr in _BOX_FIELDS.items()})
        extras = {field: data[field][p0:p1] for field in _OPTIONAL_POINT_FIELDS if field in data}
        if "track_id" in extras:
            extras["track_id"] = extras["track_id"].astype(np.int64)
        yield Frame(
            timestamp_us=int(data["timestamps_us"][index]),
            points=points[p0:p1],
            pose=data["poses"][index],
            sensor_origin=data["sensor_origins"][index],
            boxes=boxes,
            **extras,
        )


def read_attrs(path: Path | str) -> dict:
    """The ``attrs`` stored by :func:`write_segment` (empty if none)."""
    data = io.read_npz(path, ArchiveError, "archive", keys=("attrs_json",), required=False)
    return json.loads(str(data["attrs_json"])) if "attrs_json" in data else {}


def is_complete(path: Path | str, fingerprint: str | None = None) -> bool:
    """True when ``path`` is an intact archive (every member passes its CRC check), written
    by a producer with ``fingerprint``.

    Archives are renamed into place only once complete; the CRC check catches a file
    damaged since, and the fingerprint keeps a resumed run from reusing segments made
    under another configuration.
    """
    if not Path(path).exists():
        return False
    try:
        io.verify_npz(path, ArchiveError, "archive")
        attrs = read_attrs(path)
    except (ArchiveError, ValueError, KeyError):
        return False
    return fingerprint is None or attrs.get("fingerprint") == fingerprint
