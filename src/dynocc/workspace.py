"""Put a checkout back in its last good state after a failed run.

DVC deletes a stage's outputs before it runs the stage, and the metrics, plots and report
are tracked in git rather than in the DVC cache, so a stage that fails on a bad override
or a missing input leaves them deleted; ``dvc exp run -S ...`` also leaves ``params.yaml``
composed with the experiment's overrides, which a later plain ``dvc repro`` would run.

``python -m dynocc.workspace restore`` (``make restore``):

1. rewrites ``params.yaml`` as the composition of ``conf/`` (what ``make params`` writes);
2. restores the git-tracked outputs (``metrics/``, ``plots/``, ``reports/``, ``dvc.lock``)
   from the last commit, leaving other local changes alone;
3. runs ``dvc checkout`` for the cached outputs (data, models).

A stage that fails inside ``dvc exp run`` does step 1 itself (:func:`restore_params`), so
``params.yaml`` never keeps a failed experiment's composition.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import subprocess
import sys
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


def restore(root: Path | None = None, dvc_checkout: bool = True) -> list[str]:
    """Steps 1-3 of the module doc in the checkout ``root``; returns what was restored."""
    root = Path(root or repo_root())
    restored = []
    restore_params(root)
    restored.append("params.yaml")
    tracked = [
        path
        for path in GIT_TRACKED_OUTPUTS
        if subprocess.run(
            ["git", "ls-files", "--error-unmatch", path],
            cwd=root,
            capture_output=True,
        ).returncode
        == 0
    ]
    if tracked:
        subprocess.run(["git", "checkout", "HEAD", "--", *tracked], cwd=root, check=True)
        restored += tracked
    dvc = shutil.which("dvc") or str(Path(sys.executable).with_name("dvc"))
    if dvc_checkout and (root / "dvc.lock").exists() and Path(dvc).exists():
        subprocess.run([dvc, "checkout", "--quiet"], cwd=root, check=False)
        restored.append("dvc checkout")
    return restored


def in_dvc_experiment() -> bool:
    """Whether this process runs a stage of ``dvc exp run``."""
    return bool(os.environ.get("DVC_EXP_NAME"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("command", choices=["restore"])
    parser.add_argument("--no-dvc-checkout", action="store_true")
    args = parser.parse_args(argv)
    restored = restore(dvc_checkout=not args.no_dvc_checkout)
    print("restored: " + ", ".join(restored))
    return 0


if __name__ == "__main__":
    sys.exit(main())
