"""Put a checkout back in its last good state after a failed run, never losing work.

DVC deletes a stage's outputs before it runs the stage, and the metrics, plots and report
are tracked in git rather than in the DVC cache, so a stage that fails on a bad override
or a missing input leaves them deleted; ``dvc exp run -S ...`` also leaves ``params.yaml``
composed with the experiment's overrides, which a later plain ``dvc repro`` would run.

``python -m dynocc.workspace restore`` (``make restore``):

1. rewrites ``params.yaml`` as the composition of ``conf/`` (what ``make params`` writes);
2. picks the lock to restore: the committed ``dvc.lock`` when the DVC cache holds every
   output it names, else the checkout's own ``dvc.lock`` (after a fresh ``make demo`` the
   committed one names checkpoints this clone never made: checking it out would delete the
   trained models);
3. with the committed lock, restores it and the git-tracked outputs (``metrics/``,
   ``plots/``, ``reports/``) from the last commit; with the checkout's lock, restores only
   the git-tracked outputs that are missing; other local changes stay;
4. runs ``dvc checkout`` for each cached output of that lock whose data the cache holds,
   and leaves every other output as it is (never deletes what it cannot replace), listing
   them with the way back (``dvc repro`` rebuilds them, ``dvc pull`` fetches them from a
   remote).

A stage that fails inside ``dvc exp run`` does step 1 itself (:func:`restore_params`), so
``params.yaml`` never keeps a failed experiment's composition.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from dynocc.mlflow_runs import repo_root

log = logging.getLogger(__name__)

GIT_TRACKED_OUTPUTS = ("metrics", "plots", "reports", "dvc.lock")


def restore_params(root: Path) -> None:
    """Rewrite ``root/params.yaml`` as the composition of ``conf/`` without overrides."""
    import yaml

    from dynocc import io
    from dynocc.config.compose import composed_params

    io.write_text(root / "params.yaml", yaml.safe_dump(composed_params(), sort_keys=False))


def _git(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True)


def _dvc() -> str | None:
    dvc = shutil.which("dvc") or str(Path(sys.executable).with_name("dvc"))
    return dvc if Path(dvc).exists() else None


def cache_dir(root: Path) -> Path:
    """The DVC cache folder of the checkout ``root`` (``dvc cache dir``; ``.dvc/cache``
    when DVC cannot say)."""
    dvc = _dvc()
    if dvc is not None:
        found = subprocess.run([dvc, "cache", "dir"], cwd=root, capture_output=True, text=True)
        if found.returncode == 0 and found.stdout.strip():
            return Path(found.stdout.strip().splitlines()[-1])
    return root / ".dvc" / "cache"


def _cached_object(cache: Path, md5: str) -> Path | None:
    """The cache file of ``md5`` (DVC 3's ``files/md5/`` layout, or DVC 2's), if present."""
    for folder in (cache / "files" / "md5", cache):
        candidate = folder / md5[:2] / md5[2:]
        if candidate.is_file():
            return candidate
    return None


def in_cache(cache: Path, md5: str) -> bool:
    """Whether the cache holds all of ``md5``: the file, or a folder's listing
    (``<md5>.dir``) and every file it lists."""
    listing = _cached_object(cache, md5)
    if listing is None:
        return False
    if not md5.endswith(".dir"):
        return True
    try:
        entries = json.loads(listing.read_text())
    except (OSError, ValueError):
        return False
    return all(_cached_object(cache, entry["md5"]) is not None for entry in entries)


def lock_outputs(lock_text: str) -> dict[str, str]:
    """``{output path: md5}`` of every output a ``dvc.lock`` text names."""
    import yaml

    lock = yaml.safe_load(lock_text) or {}
    outputs = {}
    for stage in (lock.get("stages") or {}).values():
        for out in stage.get("outs") or []:
            if out.get("md5"):
                outputs[out["path"]] = out["md5"]
    return outputs


def _file_md5(path: Path) -> str | None:
    """The md5 of a file (what ``dvc.lock`` records for it), None for a folder or nothing."""
    import hashlib

    if not path.is_file():
        return None
    digest = hashlib.md5()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass
class RestoreReport:
    """What :func:`restore` did: ``restored`` (what it put back), ``kept`` (cached outputs
    it left as they are, with the reason) and ``lock`` (which ``dvc.lock`` it restored)."""

    restored: list[str] = field(default_factory=list)
    kept: dict[str, str] = field(default_factory=dict)
    lock: str = "none"

    def lines(self) -> list[str]:
        lines = ["restored: " + (", ".join(self.restored) or "nothing")]
        if self.lock == "workspace":
            lines.append(
                "kept this checkout's dvc.lock: the DVC cache lacks outputs the committed "
                "dvc.lock names (they were made elsewhere)"
            )
        if self.kept:
            lines.append(f"warning: {len(self.kept)} output(s) not restored, left as they are:")
            lines += [f"  {path}: {why}" for path, why in self.kept.items()]
            lines.append(
                "  get them back with `dvc repro` (rebuilds them) or `dvc pull` (from a DVC "
                "remote that holds them)"
            )
        return lines


def restore(root: Path | None = None, dvc_checkout: bool = True) -> RestoreReport:
    """Steps 1-4 of the module doc in the checkout ``root``."""
    root = Path(root or repo_root())
    report = RestoreReport()
    restore_params(root)
    report.restored.append("params.yaml")
    tracked = [
        path
        for path in GIT_TRACKED_OUTPUTS
        if path != "dvc.lock" and _git(root, "ls-files", "--error-unmatch", path).returncode == 0
    ]
    committed = _git(root, "show", "HEAD:dvc.lock")
    committed_lock = committed.stdout if committed.returncode == 0 else None
    dvc = _dvc() if dvc_checkout else None
    cache = cache_dir(root) if dvc is not None else root / ".dvc" / "cache"
    git_outputs = set(_git(root, "ls-files", *tracked).stdout.split()) if tracked else set()

    def cached_outputs(lock_text: str) -> dict[str, str]:
        return {
            path: md5
            for path, md5 in lock_outputs(lock_text).items()
            if path not in git_outputs and not any(path.startswith(f"{t}/") for t in tracked)
        }

    current = root / "dvc.lock"
    use_committed = (
        committed_lock is None
        or not dvc_checkout
        or all(in_cache(cache, md5) for md5 in cached_outputs(committed_lock).values())
    )
    if use_committed:
        from_head = [*tracked, *(["dvc.lock"] if committed_lock is not None else [])]
        if from_head:
            _git(root, "checkout", "HEAD", "--", *from_head)
        report.restored += from_head
        report.lock = "committed" if committed_lock is not None else "none"
    else:
        missing = sorted(p for p in git_outputs if not (root / p).exists())
        if missing:
            _git(root, "checkout", "HEAD", "--", *missing)
            report.restored.append(f"{len(missing)} missing git-tracked file(s)")
        report.lock = "workspace" if current.exists() else "none"
    if dvc is None or not current.exists():
        return report
    available = []
    for path, md5 in cached_outputs(current.read_text()).items():
        if _file_md5(root / path) == md5:
            continue  # already what the lock names (an output DVC does not cache, say)
        if in_cache(cache, md5):
            available.append(path)
        else:
            report.kept[path] = "not in the DVC cache" + (
                "" if (root / path).exists() else " (and not in the workspace)"
            )
    if available:
        subprocess.run([dvc, "checkout", "--quiet", *available], cwd=root, check=False)
        report.restored.append(f"dvc checkout of {len(available)} output(s)")
    return report


def in_dvc_experiment() -> bool:
    """Whether this process runs a stage of ``dvc exp run``."""
    return bool(os.environ.get("DVC_EXP_NAME"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("command", choices=["restore"])
    parser.add_argument("--no-dvc-checkout", action="store_true")
    args = parser.parse_args(argv)
    report = restore(dvc_checkout=not args.no_dvc_checkout)
    first, *notes = report.lines()
    print(first)
    for line in notes:  # what it kept, and how to get it back
        print(line, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
