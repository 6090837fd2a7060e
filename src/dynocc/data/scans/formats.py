"""Point cloud files of one LiDAR scan: KITTI ``.bin``, PCD (``.pcd``) and PLY (``.ply``).

Every reader returns the points as ``(N, 3)`` float32 x, y, z in the file's own frame
(the sensor's, metres) and an optional ``(N,)`` float32 intensity, and raises
:class:`dynocc.errors.SourceError` naming the file and what is wrong with it.

* KITTI ``.bin``: little-endian float32 records ``x, y, z, intensity`` (16 bytes a point).
* PCD (PCL's format, version 0.7): a text header (``FIELDS``, ``SIZE``, ``TYPE``,
  ``COUNT``, ``WIDTH``, ``HEIGHT``, ``POINTS``, ``DATA``), then ``DATA ascii`` (one point a
  line) or ``DATA binary`` (packed little-endian records). Fields ``x y z`` are required,
  ``intensity`` is read where present. ``binary_compressed`` is not supported.
* PLY: a text header (``format ascii 1.0`` / ``binary_little_endian 1.0`` /
  ``binary_big_endian 1.0``, ``element``, ``property``, ``end_header``); the ``vertex``
  element's properties ``x y z`` (and ``intensity`` where present). Elements before
  ``vertex`` may only have scalar properties; list properties (faces) after it are ignored.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynocc.errors import SourceError

SCAN_SUFFIXES = (".bin", ".pcd", ".ply")
_BIN_POINT_BYTES = 16  # float32 x, y, z, intensity
_PCD_TYPES = {
    ("F", 4): "f4",
    ("F", 8): "f8",
    ("I", 1): "i1",
    ("I", 2): "i2",
    ("I", 4): "i4",
    ("I", 8): "i8",
    ("U", 1): "u1",
    ("U", 2): "u2",
    ("U", 4): "u4",
    ("U", 8): "u8",
}
_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


def read_scan(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """The points ``(N, 3)`` float32 (sensor frame, m) and intensity ``(N,)`` float32 or
    None of one scan file, by its suffix (``.bin``, ``.pcd``, ``.ply``)."""
    path = Path(path)
    readers = {".bin": read_bin, ".pcd": read_pcd, ".ply": read_ply}
    reader = readers.get(path.suffix.lower())
    if reader is None:
        raise SourceError(f"{path}: not a scan file (expected one of {list(SCAN_SUFFIXES)})")
    return reader(path)


def read_bin(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A KITTI ``.bin`` scan: float32 ``x, y, z, intensity`` records."""
    data = _read_bytes(path)
    if len(data) % _BIN_POINT_BYTES:
        raise SourceError(
            f"{path}: {len(data)} bytes, not a multiple of {_BIN_POINT_BYTES} "
            "(KITTI .bin: float32 x, y, z, intensity a point)"
        )
    records = np.frombuffer(data, dtype="<f4").reshape(-1, 4)
    return records[:, :3].astype(np.float32), records[:, 3].astype(np.float32)


def read_pcd(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """A PCD scan (``DATA ascii`` or ``DATA binary``), fields ``x y z`` [``intensity``]."""
    data = _read_bytes(path)
    header, body_start = _pcd_header(path, data)
    names = header.get("FIELDS")
    if not names:
        raise SourceError(f"{path}: PCD header has no FIELDS line")
    count = len(names)
    sizes = _pcd_ints(path, header, "SIZE", count)
    types = header.get("TYPE", [])
    counts = _pcd_ints(path, header, "COUNT", count) if "COUNT" in header else [1] * count
    if len(types) != count:
        raise SourceError(f"{path}: PCD TYPE has {len(types)} entries for {count} FIELDS")
    missing = [axis for axis in ("x", "y", "z") if axis not in names]
    if missing:
        raise SourceError(f"{path}: PCD has no field {missing[0]!r} (FIELDS {' '.join(names)})")
    dtype_fields = []
    for index, (name, size, kind, repeat) in enumerate(zip(names, sizes, types, counts)):
        code = _PCD_TYPES.get((kind.upper(), size))
        if code is None:
            raise SourceError(f"{path}: PCD field {name!r} has TYPE {kind} SIZE {size}")
        # Fields may repeat a name ("_" padding); each column gets a unique key.
        dtype_fields.append((f"{index}_{name}", "<" + code, (repeat,) if repeat > 1 else ()))
    dtype = np.dtype(dtype_fields)
    width = _pcd_ints(path, header, "WIDTH", 1)[0]
    height = _pcd_ints(path, header, "HEIGHT", 1)[0] if "HEIGHT" in header else 1
    points = _pcd_ints(path, header, "POINTS", 1)[0] if "POINTS" in header else width * height
    if points != width * height:
        raise SourceError(f"{path}: PCD POINTS {points} is not WIDTH x HEIGHT {width * height}")
    mode = (header.get("DATA") or ["?"])[0].lower()
    body = data[body_start:]
    if mode == "ascii":
        records = _pcd_ascii(path, body, dtype, points, sum(counts))
    elif mode == "binary":
        if len(body) < points * dtype.itemsize:
            raise SourceError(
                f"{path}: PCD binary data has {len(body)} bytes, {points} points of "
                f"{dtype.itemsize} bytes need {points * dtype.itemsize}"
            )
        records = np.frombuffer(body, dtype=dtype, count=points)
    else:
        raise SourceError(f"{path}: PCD DATA {mode!r} is not supported (ascii or binary)")
    key = {name: f"{index}_{name}" for index, name in enumerate(names)}
    xyz = np.stack([records[key[axis]] for axis in ("x", "y", "z")], axis=1)
    intensity = records[key["intensity"]] if "intensity" in key else None
    return _as_points(xyz, intensity)


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """A PLY scan (ASCII or binary), the ``vertex`` element's ``x y z`` [``intensity``]."""
    data = _read_bytes(path)
    body_start, byte_order, elements = _ply_header(path, data)
    names = [name for name, _, _ in elements]
    if "vertex" not in names:
        raise SourceError(f"{path}: PLY has no 'vertex' element")
    vertex_at = names.index("vertex")
    _, num_vertices, properties = elements[vertex_at]
    property_names = [name for name, _ in properties]
    missing = [axis for axis in ("x", "y", "z") if axis not in property_names]
    if missing:
        raise SourceError(f"{path}: PLY vertex has no property {missing[0]!r}")
    for name, _, props in elements[: vertex_at + 1]:
        lists = [prop for prop, code in props if code is None]
        if lists:
            raise SourceError(
                f"{path}: PLY element {name!r} has list property {lists[0]!r} before or in "
                "the vertices (not supported)"
            )
    body = data[body_start:]
    if byte_order is None:
        records = _ply_ascii(path, body, elements[:vertex_at], properties, num_vertices)
    else:
        skip = sum(
            count * sum(np.dtype(code).itemsize for _, code in props)
            for _, count, props in elements[:vertex_at]
        )
        dtype = np.dtype([(name, byte_order + code) for name, code in properties])
        if len(body) < skip + num_vertices * dtype.itemsize:
            raise SourceError(
                f"{path}: PLY binary data ends before its {num_vertices} vertices "
                f"({len(body)} bytes)"
            )
        records = np.frombuffer(body, dtype=dtype, count=num_vertices, offset=skip)
    xyz = np.stack([records[axis] for axis in ("x", "y", "z")], axis=1)
    intensity = records["intensity"] if "intensity" in property_names else None
    return _as_points(xyz, intensity)


def _read_bytes(path: Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as error:
        raise SourceError(f"{path}: scan cannot be read ({error.strerror or error})") from None


def _as_points(xyz: np.ndarray, intensity: np.ndarray | None):
    points = np.ascontiguousarray(xyz, dtype=np.float32)
    if intensity is not None:
        intensity = np.ascontiguousarray(intensity, dtype=np.float32)
    return points, intensity


def _pcd_header(path: Path, data: bytes) -> tuple[dict[str, list[str]], int]:
    """``{KEY: values}`` of the PCD header and the byte offset where the data begin."""
    header: dict[str, list[str]] = {}
    offset = 0
    while offset < len(data):
        end = data.find(b"\n", offset)
        end = len(data) if end < 0 else end
        line = data[offset:end].decode("latin-1").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            return header, offset
    raise SourceError(f"{path}: not a PCD file (no DATA line in its header)")


def _pcd_ints(path: Path, header: dict, key: str, count: int) -> list[int]:
    values = header.get(key)
    if values is None:
        raise SourceError(f"{path}: PCD header has no {key} line")
    try:
        numbers = [int(v) for v in values]
    except ValueError:
        raise SourceError(f"{path}: PCD {key} is not integers: {' '.join(values)}") from None
    if len(numbers) != count or any(n < 0 for n in numbers):
        raise SourceError(f"{path}: PCD {key} has {values}, expected {count} counts >= 0")
    return numbers


def _pcd_ascii(path: Path, body: bytes, dtype: np.dtype, points: int, columns: int):
    try:
        values = np.array(body.decode("latin-1").split(), dtype=np.float64)
    except ValueError:
        raise SourceError(f"{path}: PCD ascii data has a value that is not a number") from None
    if values.size != points * columns:
        raise SourceError(
            f"{path}: PCD ascii data has {values.size} values, {points} points of "
            f"{columns} need {points * columns}"
        )
    table = values.reshape(points, columns)
    records = np.zeros(points, dtype=dtype)
    column = 0
    for name in dtype.names:
        shape = dtype[name].shape
        width = int(np.prod(shape)) if shape else 1
        chunk = table[:, column : column + width]
        records[name] = chunk.reshape((points, *shape)) if shape else chunk[:, 0]
        column += width
    return records


def _ply_header(path: Path, data: bytes):
    """Byte offset of the data, byte order (None: ASCII) and ``[(element, count,
    [(property, numpy code or None for a list)])]`` of a PLY header."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise SourceError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    newline = data.find(b"\n", end)
    body_start = len(data) if newline < 0 else newline + 1
    byte_order = "?"
    elements: list[tuple[str, int, list]] = []
    for number, raw in enumerate(data[:end].decode("latin-1").splitlines()[1:], start=2):
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if len(words) < 2 or words[1] not in _PLY_FORMATS:
                raise SourceError(f"{path}: PLY format {' '.join(words[1:])!r} is not supported")
            byte_order = _PLY_FORMATS[words[1]]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements and len(words) >= 3:
            if words[1] == "list":
                elements[-1][2].append((words[-1], None))
            elif words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise SourceError(f"{path}: PLY header line {number}: type {words[1]!r}")
        else:
            raise SourceError(f"{path}: PLY header line {number} is not understood: {raw!r}")
    if byte_order == "?":
        raise SourceError(f"{path}: PLY header has no format line")
    return body_start, byte_order, elements


def _ply_ascii(path: Path, body: bytes, before: list, properties: list, num_vertices: int):
    lines = body.decode("latin-1").splitlines()
    skip = sum(count for _, count, _ in before)
    rows = lines[skip : skip + num_vertices]
    if len(rows) < num_vertices:
        raise SourceError(
            f"{path}: PLY ascii data has {len(rows)} vertex lines, expected {num_vertices}"
        )
    try:
        table = np.array([row.split()[: len(properties)] for row in rows], dtype=np.float64)
    except ValueError:
        raise SourceError(
            f"{path}: PLY ascii vertex lines are not {len(properties)} numbers each"
        ) from None
    if table.shape != (num_vertices, len(properties)):
        raise SourceError(f"{path}: PLY ascii vertex lines are not {len(properties)} numbers each")
    return {name: table[:, index] for index, (name, _) in enumerate(properties)}
