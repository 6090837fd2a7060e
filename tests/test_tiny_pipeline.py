"""The whole DVC pipeline of ``experiment=tiny``, every stage, through ``dvc repro``.

A scratch copy of the checkout's files (what git tracks or would track, no outputs) gets the
tiny composition as its ``params.yaml`` and runs ``dvc repro`` with the stages' own commands,
so the test sees what a person with a fresh clone sees. The stages' ``python`` is a warm
interpreter (:mod:`warm_python`): each stage still runs in a process of its own, forked from
one that imported torch, Lightning, MLflow and the stage modules of the scratch copy once,
instead of paying those imports in each of the pipeline's stages.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml
from warm_python import WarmPython

REPO = Path(__file__).resolve().parents[1]


def _scratch_copy(target: Path) -> Path:
    """The checkout's tracked and untracked-but-not-ignored files, copied to ``target``."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        check=True,
        capture_output=True,
    ).stdout.split(b"\0")
    for name in filter(None, (entry.decode() for entry in listed)):
        source = REPO / name
        if not source.is_file():
            continue  # deleted in the worktree but still in the index
        (target / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target / name)
    subprocess.run(["git", "init", "-q"], cwd=target, check=True)
    return target


def _stage_names(dvc_yaml: dict, params: dict) -> set[str]:
    """Every stage name of ``dvc.yaml``, ``foreach`` entries as ``<stage>@<key>``."""
    names = set()
    for name, stage in dvc_yaml["stages"].items():
        if "foreach" not in stage:
            names.add(name)
            continue
        entries = stage["foreach"]
        if isinstance(entries, str):  # ${predictors}
            entries = params[entries.strip("${}")]
        names.update(f"{name}@{key}" for key in entries)
    return names


def test_the_tiny_experiment_runs_every_stage_of_the_dvc_pipeline(tmp_path):
    root = _scratch_copy(tmp_path / "clone")
    env = {
        **os.environ,
        "PYTHONPATH": str(root / "src"),
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
    }
    for name in ("DVC_ROOT", "DVC_EXP_NAME", "DVC_EXP_BASELINE_REV"):
        env.pop(name, None)
    with WarmPython(tmp_path / "warm", env) as python:
        env["PATH"] = f"{python.bin}{os.pathsep}{env['PATH']}"
        _repro_and_check(root, env)


def _repro_and_check(root: Path, env: dict[str, str]) -> None:
    compose = [sys.executable, "-m", "dynocc.config.compose", "--write"]
    compose += ["--params", str(root / "params.yaml"), "experiment=tiny", "tracking.enabled=false"]
    subprocess.run(compose, cwd=root, env=env, check=True)
    for committed in ("dvc.lock", "metrics/eval.json"):  # the demo's, from git
        (root / committed).unlink(missing_ok=True)
    dvc = Path(sys.executable).parent / "dvc"
    result = subprocess.run(
        [str(dvc), "repro", "--quiet"], cwd=root, env=env, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]

    params = yaml.safe_load((root / "params.yaml").read_text())
    expected = _stage_names(yaml.safe_load((root / "dvc.yaml").read_text()), params)
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    locked = set(lock)
    assert expected <= locked, f"stages that never ran: {sorted(expected - locked)}"
    simulated = lock["simulate"]["params"]["params.yaml"]["data.sim"]
    assert simulated["frames_per_segment"] == params["data"]["sim"]["frames_per_segment"]
    rows = json.loads((root / "metrics" / "eval.json").read_text())
    assert set(params["predictors"]) <= set(rows), "a predictor has no row in metrics/eval.json"
    assert all(isinstance(rows[name]["mse"], float) for name in params["predictors"])
    variants = yaml.safe_load((root / "dvc.yaml").read_text())["stages"]
    for key in variants["train_segmenter_ablation"]["foreach"]:
        assert (root / "models" / "segmenter_ablation" / key / "best.ckpt").is_file()

    # A value the schema refuses fails in check_config, before DVC removes any stage's outputs.
    kept = {path: (root / path).read_bytes() for path in ("metrics/simulate.json", "dvc.lock")}
    params["data"]["sim"]["frames_per_segment"] = 3  # fewer than the largest RGM offset
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    refused = subprocess.run(
        [str(dvc), "repro", "--quiet"], cwd=root, env=env, capture_output=True, text=True
    )
    assert refused.returncode != 0
    assert "dynocc: configuration error" in refused.stderr + refused.stdout
    assert "data.sim.frames_per_segment" in refused.stderr + refused.stdout
    assert {path: (root / path).read_bytes() for path in kept} == kept
    assert (root / "models" / "segmenter" / "best.ckpt").is_file()
