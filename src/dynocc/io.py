"""Crash-safe, repeatable file writing and checked reading.

Every file appears complete or not at all (temp file, then rename; the temp file is removed
when the write fails), with mode 0644, and an ``.npz`` has the same bytes for the same
arrays (fixed zip timestamps), so a seeded stage gives byte-identical outputs. Reading an
``.npz`` maps every way it can be broken (missing, truncated, bad CRC, bad deflate data) to
one error type naming the file.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

OUTPUT_MODE = 0o644
# A fixed timestamp for every zip member (the earliest zip allows): same arrays, same bytes.
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)
NPZ_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


@contextlib.contextmanager
def atomic_path(path: Path | str, suffix: str = "") -> Iterator[Path]:
    """Yield a temp path next to ``path``; on success rename it over ``path``, else delete it.

    ``suffix`` keeps the extension some writers insist on (``np.savez`` appends ``.npz``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{suffix}"
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, OUTPUT_MODE)  # mkstemp makes 0600
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: Path | str, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: Path | str, data: Any) -> None:
    write_text(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def save_npz(path: Path | str, compress: bool = True, **arrays: np.ndarray) -> None:
    """Save arrays into one ``.npz`` atomically, readable by ``np.load``; the bytes depend
    on the arrays only (members in the given order, fixed timestamps)."""
    compression = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with atomic_path(path, suffix=".npz") as tmp:
        with zipfile.ZipFile(tmp, "w", compression=compression, allowZip64=True) as archive:
            for name, value in arrays.items():
                info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_EPOCH)
                info.compress_type = compression
                info.external_attr = OUTPUT_MODE << 16
                with archive.open(info, "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)


def read_npz(
    path: Path | str,
    error: type[Exception],
    what: str,
    keys: list[str] | tuple[str, ...] | None = None,
    required: bool = True,
) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` (all, or those of ``keys`` it has), read and decompressed
    now.

    Any failure (missing file, not a zip, truncated, bad CRC or deflate data, and with
    ``required`` a key it lacks) raises ``error(f"{what} {path} ...")``, one line naming
    the file."""
    path = Path(path)
    if not path.exists():
        raise error(f"{what} {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            present = set(data.files)
            names = data.files if keys is None else [key for key in keys if key in present]
            arrays = {key: data[key] for key in names}
    except NPZ_READ_ERRORS as failure:
        text = str(failure).strip()
        reason = text.splitlines()[0] if text else type(failure).__name__
        raise error(f"{what} {path} is corrupt: {reason}") from None
    missing = [key for key in keys or () if key not in arrays]
    if missing and required:
        raise error(f"{what} {path} is incomplete: it has no field {missing[0]!r}")
    return arrays


def verify_npz(path: Path | str, error: type[Exception], what: str) -> None:
    """Check every member of an ``.npz`` against its CRC (a full read); ``error`` naming
    the file and the first bad member when one fails."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except NPZ_READ_ERRORS as failure:
        raise error(f"{what} {path} is corrupt: {failure}") from None
    if bad is not None:
        raise error(f"{what} {path} is corrupt: member {bad} fails its CRC check")


def save_figure(path: Path | str, figure: Any, dpi: int = 110) -> None:
    """Save a matplotlib figure as PNG atomically."""
    with atomic_path(path, suffix=".png") as tmp:
        figure.savefig(tmp, dpi=dpi, bbox_inches="tight")


def fingerprint(payload: Any) -> str:
    """Short stable hash of a JSON-able payload (a producer's configuration and version)."""
    import hashlib

    from dynocc import __version__

    text = json.dumps({"payload": payload, "version": __version__}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def atomic_copy(source: Path | str, destination: Path | str) -> None:
    import shutil

    with atomic_path(destination) as tmp:
        shutil.copyfile(source, tmp)
