"""The thin Hydra apps in pipelines/: run by hand, as a multirun sweep, and as DVC runs them.

The commands run through a warm interpreter (:mod:`warm_python`): a process of their own with
their own command line, exit status and output, with the imports done once for the module;
the missing-input test runs a cold ``python`` of its own, from the start.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient
from warm_python import WarmPython

from dynocc.config.compose import composed_params
from dynocc.mlflow_runs import PARENT_TAG, tracking_uri

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def python(tmp_path_factory):
    """``python`` with the stages' imports done once for this module's commands."""
    with WarmPython(tmp_path_factory.mktemp("warm"), dict(os.environ)) as warm:
        yield warm


def _run(python: WarmPython, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DVC_")}
    return python.run(
        [str(REPO_ROOT / "pipelines" / "simulate.py"), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_multirun_sweep_is_one_parent_with_a_child_per_job(python, workdir, tiny_sim_overrides):
    overrides = [o for o in tiny_sim_overrides if not o.startswith("data.sim.num_segments")]
    result = _run(python, ["-m", "seed=0,1", "data.sim.num_segments=1", *overrides], workdir)
    assert result.returncode == 0, result.stderr[-3000:]
    assert (workdir / "outputs" / "multirun").is_dir(), "Hydra's own output goes to outputs/"
    client = MlflowClient(tracking_uri(workdir))
    runs = client.search_runs([client.get_experiment_by_name("dynocc").experiment_id])
    children = [r for r in runs if r.info.run_name.startswith("simulate ")]
    # Children are named by their job's overrides.
    assert sorted(r.info.run_name.split()[1] for r in children) == ["seed=0", "seed=1"]
    parents = [r for r in runs if r.info.run_name.startswith("sweep:")]
    assert len(children) == 2 and len(parents) == 1
    assert {c.data.tags[PARENT_TAG] for c in children} == {parents[0].info.run_id}
    assert sorted(c.data.params["seed"] for c in children) == ["0", "1"]
    # The parent ends with its children, with a summary.
    parent = client.get_run(parents[0].info.run_id)
    assert parent.info.status == "FINISHED"
    assert parent.data.metrics["summary.children"] == 2
    assert parent.data.metrics["summary.children_finished"] == 2
    jobs = sorted((workdir / "outputs" / "multirun").glob("*/*/[01]"))
    assert [sorted(p.name for p in (job / "data/sim/segments").iterdir()) for job in jobs] == [
        ["sim_s0_000.npz"],
        ["sim_s1_000.npz"],
    ], "each job writes its outputs in its own folder"
    assert not (workdir / "data").exists()


def test_dvc_style_invocation_runs_exactly_params_yaml(python, workdir, tiny_sim_overrides):
    params = composed_params(tiny_sim_overrides)
    (workdir / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    hydra_args = [
        "--config-dir",
        ".",
        "--config-name",
        "params",
        "hydra.run.dir=.",
        "hydra.output_subdir=null",
        "hydra/job_logging=stdout",
        "hydra/hydra_logging=none",
    ]
    result = _run(python, hydra_args, workdir)
    assert result.returncode == 0, result.stderr[-3000:]
    assert not (workdir / "outputs").exists() and not (workdir / ".hydra").exists()
    client = MlflowClient(tracking_uri(workdir))
    (run,) = client.search_runs([client.get_experiment_by_name("dynocc").experiment_id])
    assert run.data.params["data.sim.lidar.azimuth_steps"] == "256"


def test_bad_override_exits_with_a_message_naming_the_key(python, workdir):
    result = _run(python, ["grid.resolution_m=-1"], workdir)
    assert result.returncode == 2
    assert "grid.resolution_m must be > 0, got -1" in result.stderr
    result = _run(python, ["+data.sim.lidar.num_lasers=3"], workdir)
    assert result.returncode == 2
    assert "data.sim.lidar.num_lasers" in result.stderr


def test_a_misspelt_key_is_named_with_the_closest_valid_one(python, workdir):
    result = _run(python, ["simulat.num_workers=2"], workdir)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "dynocc: configuration error: simulat.num_workers is not a configuration key "
        "(did you mean simulate.num_workers?)"
    ]
    assert "+simulat" not in result.stderr, "not Hydra's hint, which leads into a second error"


def test_missing_input_exits_with_a_message_naming_it(workdir):
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "pipelines" / "preprocess.py"), "tracking.enabled=false"],
        cwd=workdir,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 3
    assert "data/sim/manifest.json does not exist: run the simulate stage first" in result.stderr


def test_a_hand_run_pointed_elsewhere_touches_no_pipeline_output(workdir, tiny_sim_overrides):
    """``paths.output_root`` sends every output of a hand run elsewhere; inputs still come
    from the checkout, and simulate writes under ``paths.sim`` whatever ``data.root`` says."""
    from dynocc.config.compose import compose_conf
    from dynocc.stages import hydra_entry, preprocess, simulate

    hydra_entry(simulate.run, compose_conf([*tiny_sim_overrides, "tracking.enabled=false"]))
    before = sorted(p.relative_to(workdir) for p in workdir.rglob("*") if p.is_file())
    elsewhere = workdir.parent / f"{workdir.name}-elsewhere"
    cfg = compose_conf(
        [*tiny_sim_overrides, "tracking.enabled=false", f"paths.output_root={elsewhere}"]
    )
    hydra_entry(preprocess.run, cfg)
    after = sorted(p.relative_to(workdir) for p in workdir.rglob("*") if p.is_file())
    assert after == before, "nothing written into the checkout"
    assert (elsewhere / "data/grids/manifest.json").exists()
    assert (elsewhere / "metrics/preprocess.json").exists()
    assert (elsewhere / "plots/preprocess/test.png").exists()
    # simulate with another source's data.root: its archives still go to paths.sim.
    other = workdir / "kitti"
    cfg = compose_conf(
        [
            *tiny_sim_overrides,
            "tracking.enabled=false",
            f"data.root={other}",
            "data.sim.num_segments=1",
        ]
    )
    hydra_entry(simulate.run, cfg)
    assert not other.exists()
    assert (workdir / "data/sim/manifest.json").exists()
