"""Crash-safe, repeatable file writing and checked reading.

Every file appears complete or not at all (temp file, then rename; the temp file is removed
when the write fails), with mode 0644, and an ``.npz`` has the same bytes for the same
arrays (fixed zip timestamps), so a seeded stage gives byte-identical outputs. A write that
fails because of where it goes (read-only folder, full disk, a path through a file) raises
:class:`dynocc.errors.OutputError`, one line naming the path and the cause. Reading an
``.npz`` maps every way it can be broken (missing, truncated, bad CRC, bad deflate data) to
one error type naming the file.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from dynocc.errors import OutputError

OUTPUT_MODE = 0o644
# A fixed timestamp for every zip member (the earliest zip allows): same arrays, same bytes.
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)
NPZ_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


# The causes of a failed write that lie with where the output goes, not with the data.
OUTPUT_ERRNOS = {
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EROFS: "read-only file system",
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
    errno.EEXIST: "a part of the path is a file, not a folder",
    errno.EISDIR: "it is a folder",
}


# The causes that only a write meets (EACCES, ENOTDIR can be a read's too).
WRITE_ONLY_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS})


def output_error(path: Path | str, failure: OSError) -> OutputError | None:
    """The :class:`OutputError` for a write of ``path`` that failed with ``failure``, or
    None when ``failure`` is no output problem (a missing source file, say)."""
    cause = OUTPUT_ERRNOS.get(failure.errno)
    if cause is None:
        return None
    error = OutputError(failure.errno, f"cannot write {path}: {cause}")
    error.filename = str(path)
    return error


@contextlib.contextmanager
def atomic_path(path: Path | str, suffix: str = "") -> Iterator[Path]:
    """Yield a temp path next to ``path``; on success rename it over ``path``, else delete it.

    ``suffix`` keeps the extension some writers insist on (``np.savez`` appends ``.npz``).
    Raises :class:`OutputError` (naming ``path``) when the folder cannot be made or written
    (read-only, full, a path through a file) or ``path`` is a folder; ``path`` keeps its
    previous content then.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.is_dir():
            raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
        fd, tmp_name = tempfile.mkstemp(
            dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{suffix}"
        )
    except OSError as failure:
        error = output_error(path, failure)
        if error is None:
            raise
        raise error from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, OUTPUT_MODE)  # mkstemp makes 0600
        os.replace(tmp, path)
    except OutputError:
        raise
    except OSError as failure:
        error = output_error(path, failure)
        if error is None:
            raise
        raise error from None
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


def remove_unlisted(folder: Path | str, keep: list[Path], pattern: str = "*.npz") -> list[Path]:
    """Delete the files of ``folder`` matching ``pattern`` that ``keep`` does not name (the
    segments of an earlier configuration, once the new manifest is written); return them.

    A stage whose outputs DVC keeps between runs (``persist: true``) calls it after writing
    its manifest, so a folder never holds segments its manifest does not list."""
    folder = Path(folder)
    wanted = {Path(path).resolve() for path in keep}
    stale = sorted(p for p in folder.glob(pattern) if p.resolve() not in wanted)
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


def atomic_copy(source: Path | str, destination: Path | str) -> None:
    import shutil

    with atomic_path(destination) as tmp:
        shutil.copyfile(source, tmp)
