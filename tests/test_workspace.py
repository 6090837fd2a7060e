"""After a failed run, ``make restore`` (``python -m dynocc.workspace restore``) puts the
checkout back in its last good state, and a failed stage of ``dvc exp run`` puts
``params.yaml`` back itself."""

from __future__ import annotations

import subprocess

import pytest
import yaml

from dynocc.config.compose import composed_params


def _git(root, *args):
    subprocess.run(["git", *args], cwd=root, check=True, capture_output=True)


@pytest.fixture
def checkout(workdir):
    """A git checkout with the composed params.yaml and a committed metrics file."""
    (workdir / "params.yaml").write_text(yaml.safe_dump(composed_params(), sort_keys=False))
    (workdir / "metrics").mkdir()
    (workdir / "metrics/eval.json").write_text('{"mse": 0.028}\n')
    _git(workdir, "init", "-q")
    _git(workdir, "add", "-A")
    _git(workdir, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "good")
    return workdir


def test_restore_puts_back_params_and_the_outputs_a_failed_run_deleted(checkout):
    from dynocc.workspace import restore

    good = (checkout / "params.yaml").read_text()
    # What a failed `dvc exp run -S data=...` leaves: params.yaml composed with the
    # override, the stage's git-tracked outputs deleted.
    params = yaml.safe_load(good)
    params["data"]["source"] = "semantickitti"
    (checkout / "params.yaml").write_text(yaml.safe_dump(params))
    (checkout / "metrics/eval.json").unlink()
    (checkout / "notes.txt").write_text("mine")  # other local work stays
    restored = restore(checkout, dvc_checkout=False).restored
    assert (checkout / "params.yaml").read_text() == good
    assert (checkout / "metrics/eval.json").read_text() == '{"mse": 0.028}\n'
    assert (checkout / "notes.txt").read_text() == "mine"
    assert restored[:2] == ["params.yaml", "metrics"]


def test_a_stage_failing_inside_dvc_exp_run_restores_params_yaml(checkout, monkeypatch, capsys):
    from dynocc.config.compose import compose_conf
    from dynocc.errors import SourceError
    from dynocc.stages import hydra_entry

    good = (checkout / "params.yaml").read_text()
    (checkout / "params.yaml").write_text("data: {source: semantickitti}\n")

    def failing(cfg, sweep=None, output_dir=None):
        raise SourceError(
            "data/semantickitti/sequences: SemanticKITTI 'sequences' folder does not exist"
        )

    with pytest.raises(SystemExit) as exited:
        hydra_entry(failing, compose_conf([]))
    assert exited.value.code == 3
    assert (checkout / "params.yaml").read_text() != good, "outside dvc exp run: untouched"
    monkeypatch.setenv("DVC_EXP_NAME", "bushy-lamb")
    with pytest.raises(SystemExit) as exited:
        hydra_entry(failing, compose_conf([]))
    assert exited.value.code == 3
    assert (checkout / "params.yaml").read_text() == good
    assert "make restore" in capsys.readouterr().err


# ------------------------------------------------------------ restore against the DVC cache

STAGES = """\
stages:
  train:
    cmd: python -c "import os, time; os.makedirs('models', exist_ok=True);
      open('models/m.bin', 'w').write(str(time.time_ns()))"
    outs:
      - models
  report:
    cmd: python -c "open('report.txt', 'w').write('same bytes every run')"
    outs:
      - report.txt
"""


def _dvc_path():
    import shutil
    import sys
    from pathlib import Path

    return shutil.which("dvc") or str(Path(sys.executable).with_name("dvc"))


def _dvc_run(root, *args):
    subprocess.run([_dvc_path(), *args], cwd=root, check=True, capture_output=True)


@pytest.fixture
def dvc_checkout(checkout):
    """The checkout as a DVC repo whose committed dvc.lock names a non-deterministic model
    (like the trained checkpoints) and a deterministic report."""
    _dvc_run(checkout, "init", "-q")
    (checkout / "dvc.yaml").write_text(STAGES)
    _dvc_run(checkout, "repro", "-q")
    _git(checkout, "add", "-A")
    _git(checkout, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "results")
    return checkout


def test_restore_after_a_fresh_rerun_keeps_the_models_the_cache_cannot_replace(dvc_checkout):
    """A fresh clone has no cache for the committed models; its own re-run makes others."""
    import shutil

    from dynocc.workspace import restore

    root = dvc_checkout
    shutil.rmtree(root / ".dvc" / "cache")
    _dvc_run(root, "repro", "-q", "-f")
    model = (root / "models/m.bin").read_text()
    lock = (root / "dvc.lock").read_text()
    report = restore(root)
    assert (root / "models/m.bin").read_text() == model, "the trained model stays"
    assert (root / "dvc.lock").read_text() == lock, "the lock that describes it stays"
    assert report.lock == "workspace" and report.kept == {}
    assert any("kept this checkout's dvc.lock" in line for line in report.lines())


def test_restore_brings_back_a_deleted_output_the_cache_holds(dvc_checkout):
    import shutil

    from dynocc.workspace import restore

    root = dvc_checkout
    model = (root / "models/m.bin").read_text()
    shutil.rmtree(root / "models")  # what a failed `dvc exp run` leaves
    (root / "report.txt").unlink()
    report = restore(root)
    assert report.lock == "committed" and report.kept == {}
    assert (root / "models/m.bin").read_text() == model
    assert (root / "report.txt").read_text() == "same bytes every run"


def test_restore_never_removes_an_output_it_cannot_replace_and_says_how(dvc_checkout):
    import shutil

    from dynocc.workspace import restore

    root = dvc_checkout
    shutil.rmtree(root / ".dvc" / "cache")  # e.g. `dvc gc`, or a clone without the cache
    (root / "report.txt").unlink()
    model = (root / "models/m.bin").read_text()
    report = restore(root)
    assert (root / "models/m.bin").read_text() == model
    assert set(report.kept) == {"models", "report.txt"}
    assert "not in the workspace" in report.kept["report.txt"]
    text = "\n".join(report.lines())
    assert "warning: 2 output(s) not restored" in text
    assert "dvc repro" in text and "dvc pull" in text


# ------------------------------------------------- persistent outputs hold one configuration


def test_remove_unlisted_deletes_only_what_the_manifest_does_not_name(tmp_path):
    from dynocc import io

    for name in ("a.npz", "b.npz", "c.npz", "notes.txt"):
        (tmp_path / name).write_text(name)
    removed = io.remove_unlisted(tmp_path, [tmp_path / "a.npz", tmp_path / "b.npz"])
    assert removed == [tmp_path / "c.npz"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "b.npz", "notes.txt"]


def test_simulate_with_fewer_segments_leaves_no_stale_segment(workdir, tiny_sim_overrides):
    """What `dvc exp apply` of a smaller experiment does to the persistent data/sim."""
    import json

    from dynocc.config.compose import compose_conf
    from dynocc.stages import simulate

    overrides = [*tiny_sim_overrides, "tracking.enabled=false"]
    simulate.run(compose_conf([*overrides, "data.sim.num_segments=3"]))
    simulate.run(compose_conf([*overrides, "data.sim.num_segments=2"]))
    manifest = json.loads((workdir / "data/sim/manifest.json").read_text())
    listed = sorted(segment["file"] for segment in manifest["segments"])
    on_disk = sorted(f"segments/{p.name}" for p in (workdir / "data/sim/segments").iterdir())
    assert len(listed) == 2 and on_disk == listed
