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
    restored = restore(checkout, dvc_checkout=False)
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
