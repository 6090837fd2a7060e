"""Checked parquet access for the Waymo v2 loader: every failure a ``SourceError`` naming the
file and the field.

Whole reads of the small components, numpy columns and fixed-size lists (transforms), and
the streaming of ``lidar`` / ``lidar_pose`` rows a few at a time, grouped into frames.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from dynocc.data.waymo_v2.schema import _LASER_LABEL, KEY_LASER, KEY_SEGMENT, KEY_TIMESTAMP
from dynocc.errors import SourceError

# Rows per parquet read while streaming range images (each TOP row is ~2.7 MB of floats);
# pyarrow decodes pages as it goes, so a row group is never decoded whole.
_STREAM_BATCH_ROWS = 1
# What pyarrow raises on unreadable or corrupt files.
_ARROW_ERRORS = (pa.ArrowException, OSError, ValueError, EOFError)


def _open_parquet(path: Path, required: Sequence[str]):
    """The ``ParquetFile`` of ``path`` (footer only) after checking it has ``required``."""
    if not path.exists():
        raise SourceError(f"{path}: component file is missing")
    try:
        handle = pq.ParquetFile(path)
    except _ARROW_ERRORS as error:
        raise SourceError(f"{path}: not a readable parquet file ({error})") from None
    names = set(handle.schema_arrow.names)
    missing = [c for c in required if c not in names]
    if missing:
        raise SourceError(
            f"{path}: field '{missing[0]}' is missing"
            + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "")
        )
    return handle


def _read_table(path: Path, columns: Sequence[str]):
    try:
        return pq.ParquetFile(path).read(columns=list(columns))
    except _ARROW_ERRORS as error:
        raise SourceError(f"{path}: cannot read fields {list(columns)} ({error})") from None


def _column_numpy(table, name: str, path: Path, dtype=None) -> np.ndarray:
    column = table.column(name)
    if column.null_count:
        raise SourceError(f"{path}: field '{name}' has {column.null_count} null values")
    values = column.to_numpy()
    return values if dtype is None else values.astype(dtype)


def _fixed_lists(table, name: str, size: int, path: Path) -> np.ndarray:
    """``(rows, size)`` float64 from a (fixed-size) list column of ``size`` values per row."""
    column = table.column(name)
    if column.null_count:
        raise SourceError(f"{path}: field '{name}' has {column.null_count} null values")
    lengths = pc.list_value_length(column).to_numpy(zero_copy_only=False)
    if lengths.size and np.any(lengths != size):
        raise SourceError(
            f"{path}: field '{name}' has a row of {int(lengths[lengths != size][0])} values, expected {size}"
        )
    flat = pc.list_flatten(column)
    if isinstance(flat, pa.ChunkedArray):
        flat = flat.combine_chunks()
    if flat.null_count:
        raise SourceError(f"{path}: field '{name}' has null entries")
    return flat.to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, size)


def _check_segment_keys(table, path: Path, segment: str) -> None:
    names = table.column(KEY_SEGMENT).unique().to_pylist()
    other = [n for n in names if n != segment]
    if other:
        raise SourceError(f"{path}: field '{KEY_SEGMENT}' holds {other[0]!r}, expected {segment!r}")


def _stream_rows(
    path: Path, columns: list[str], codes: tuple[int, ...], wanted: set[int]
) -> Iterator[tuple[int, int, dict]]:
    """``(timestamp, laser, {field: numpy values})`` of the rows of ``codes`` at ``wanted``
    timestamps, in file order, reading ``_STREAM_BATCH_ROWS`` rows at a time."""
    value_columns = [c for c in columns if c not in (KEY_TIMESTAMP, KEY_LASER)]
    try:
        handle = pq.ParquetFile(path)
        batches = handle.iter_batches(batch_size=_STREAM_BATCH_ROWS, columns=columns)
        for batch in batches:
            timestamps = batch.column(KEY_TIMESTAMP).to_numpy(zero_copy_only=False)
            lasers = batch.column(KEY_LASER).to_numpy(zero_copy_only=False)
            for j in np.flatnonzero(np.isin(lasers, codes)):
                if int(timestamps[j]) not in wanted:
                    continue
                row = {}
                for name in value_columns:
                    scalar = batch.column(name)[j]
                    row[name] = (
                        None
                        if not scalar.is_valid
                        else scalar.values.to_numpy(zero_copy_only=False)
                    )
                yield int(timestamps[j]), int(lasers[j]), row
    except _ARROW_ERRORS as error:
        raise SourceError(f"{path}: cannot read fields {value_columns} ({error})") from None


def _aligned_rows(
    rows: Iterator[tuple[int, int, dict]],
    timestamps: np.ndarray,
    codes: tuple[int, ...],
    path: Path,
) -> Iterator[tuple[int, dict[int, dict]]]:
    """Group streamed rows into frames, in the order of ``timestamps``: ``(t, {laser: row})``."""
    pending: dict[tuple[int, int], dict] = {}
    done: set[int] = set()
    for timestamp in timestamps.tolist():
        needed = [(timestamp, code) for code in codes]
        while not all(key in pending for key in needed):
            try:
                t, code, row = next(rows)
            except StopIteration:
                missing = [k for k in needed if k not in pending][0]
                raise SourceError(
                    f"{path}: field '{KEY_LASER}' has no {_LASER_LABEL[missing[1]]} row at timestamp {timestamp}"
                ) from None
            if (t, code) in pending or t in done:
                raise SourceError(
                    f"{path}: two rows for timestamp {t}, laser {_LASER_LABEL[code]} ({KEY_TIMESTAMP}, {KEY_LASER})"
                )
            pending[(t, code)] = row
        done.add(timestamp)
        yield timestamp, {code: pending.pop((timestamp, code)) for code in codes}
