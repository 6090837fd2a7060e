"""Configurations the stages cannot use are refused up front, naming the key to change:
grids too small or of the wrong size, RGM offsets longer than a segment, Hydra settings
the stages do not take and callables (``_target_``) from configuration."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from dynocc.config import ConfigError, validate_config
from dynocc.config.compose import compose_conf, composed_params
from dynocc.config.hydra_settings import hydra_settings_problem

REPO = Path(__file__).resolve().parents[1]
STAGE = str(REPO / "pipelines" / "simulate.py")


def _refusal(overrides: list[str]) -> str:
    with pytest.raises(ConfigError) as error:
        validate_config(compose_conf(overrides))
    return str(error.value)


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        (["grid.size_cells=1"], "grid.size_cells must be a multiple of 16"),
        (["grid.size_cells=100"], "grid.size_cells must be a multiple of 16"),
        (["grid.size_cells=16"], "hold the ego footprint (grid.ego_footprint_x_m"),
        (["grid.resolution_m=0.05"], "hold the ego footprint (grid.ego_footprint_x_m"),
        (
            ["grid.size_cells=48", "data.sim.lidar.mount_xyz_m=[9.0,0.0,2.0]"],
            "hold the LiDAR mount (data.sim.lidar.mount_xyz_m",
        ),
    ],
)
def test_a_grid_the_stages_cannot_use_is_refused_naming_the_constraint(overrides, named):
    message = _refusal(overrides)
    assert named in message
    assert "\n" not in message


def test_grids_every_experiment_uses_are_accepted():
    for overrides in ([], ["experiment=tiny"], ["experiment=paper"], ["experiment=cpu_long"]):
        validate_config(compose_conf(overrides))
    validate_config(compose_conf(["grid.size_cells=32"]))


def test_segments_shorter_than_the_largest_rgm_offset_are_refused():
    message = _refusal(["experiment=tiny", "data.sim.frames_per_segment=4"])
    assert message.startswith("data.sim.frames_per_segment must be > 5")
    assert "preprocess.rgm_offsets" in message and message.endswith("got 4")
    message = _refusal(
        ["preprocess.rgm_offsets=[1]", "segmenter.rgm_offsets=[1]", "data.sim.frames_per_segment=1"]
    )
    assert message.startswith("data.sim.frames_per_segment must be > 1")
    validate_config(
        compose_conf(
            [
                "preprocess.rgm_offsets=[1]",
                "segmenter.rgm_offsets=[1]",
                "data.sim.frames_per_segment=2",
            ]
        )
    )


def test_segmenter_offsets_must_be_stored_by_preprocess():
    message = _refusal(["segmenter.rgm_offsets=[3]"])
    assert message.startswith("segmenter.rgm_offsets must be among preprocess.rgm_offsets")


def test_the_ablation_variants_read_stored_offsets_that_fit_the_tiny_segments():
    """dvc.yaml's RGM-offset ablation passes its variants' offsets on the command line, so
    the schema sees them only through preprocess.rgm_offsets: they must be among them."""
    stage = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]["train_segmenter_ablation"]
    variants = [yaml.safe_load(item["offsets"]) for item in stage["foreach"].values()]
    for overrides in ([], ["experiment=tiny"]):
        params = composed_params(overrides)
        stored = set(params["preprocess"]["rgm_offsets"])
        assert all(set(offsets) <= stored for offsets in variants), overrides
        assert params["data"]["sim"]["frames_per_segment"] > max(
            max(v, default=0) for v in variants
        )


# --------------------------------------------------------------------------------------
# Hydra settings and callables

DVC_HYDRA_ARGS = yaml.safe_load((REPO / "dvc.yaml").read_text())["vars"][0]["hydra_args"].split()


def _scratch_params(root: Path, extra: dict | None = None) -> Path:
    params = composed_params(["experiment=tiny", "tracking.enabled=false"])
    params.update(extra or {})
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    return root


def test_the_settings_dvc_and_people_use_are_accepted(tmp_path, monkeypatch):
    monkeypatch.chdir(_scratch_params(tmp_path))
    assert hydra_settings_problem(DVC_HYDRA_ARGS, STAGE) is None
    ablation = [*DVC_HYDRA_ARGS, "segmenter.rgm_offsets=[1,2,5]", "segmenter.variant=k5"]
    assert hydra_settings_problem(ablation, STAGE) is None
    monkeypatch.chdir(REPO)
    assert hydra_settings_problem([], STAGE) is None
    assert hydra_settings_problem(["experiment=tiny", "hydra.job.chdir=true"], STAGE) is None
    assert hydra_settings_problem(["-m", "seed=0,1", "hydra/launcher=joblib"], STAGE) is None


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("+hydra.callbacks.log._target_=pathlib.Path.touch", "hydra.callbacks is not"),
        ("+hydra.job.env_set.LD_PRELOAD=/tmp/x.so", "hydra.job.env_set is not"),
        ("hydra.verbose=true", "hydra.verbose is not"),
        ("hydra/job_logging=mine", "hydra/job_logging=mine is not accepted"),
        ("+tracking.hook._target_=os.system", "tracking.hook._target_: a '_target_' key"),
        ("++seed={_target_: os.getpid}", "seed._target_: a '_target_' key"),
    ],
)
def test_other_hydra_settings_and_targets_on_the_command_line_are_refused(override, named):
    assert named in hydra_settings_problem([override], STAGE)


def test_a_hydra_callback_in_params_yaml_never_runs(tmp_path):
    """Hydra instantiates ``hydra.callbacks`` before the stage's code runs; the stage's
    entry refuses the node first, so the callable never runs."""
    marker = tmp_path / "callback-ran"
    callback = {"touch": {"_target_": "pathlib.Path.touch", "self": str(marker)}}
    root = _scratch_params(tmp_path, {"hydra": {"callbacks": callback}})
    (root / "dvc.yaml").write_text("stages: {}\n")
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    result = subprocess.run(
        [sys.executable, STAGE, *DVC_HYDRA_ARGS],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2, result.stderr
    assert not marker.exists()
    assert result.stderr.strip().splitlines() == [
        "dynocc: configuration error: hydra.callbacks is not a Hydra setting the stages "
        "accept (hydra.callbacks.touch._target_ is set; only hydra.run.dir, hydra.sweep.dir, "
        "hydra.sweep.subdir, hydra.output_subdir, hydra.job.chdir and the hydra/job_logging, "
        "hydra/hydra_logging, hydra/launcher choices are)"
    ]
    assert not (root / "data").exists()


def test_a_target_in_params_yaml_is_refused(tmp_path, monkeypatch):
    root = _scratch_params(tmp_path)
    params = yaml.safe_load((root / "params.yaml").read_text())
    params["stream"]["sink"] = {"_target_": "os.system", "command": "true"}
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    monkeypatch.chdir(root)
    message = hydra_settings_problem(DVC_HYDRA_ARGS, STAGE)
    assert message.startswith("stream.sink._target_: a '_target_' key names a callable")


def test_check_config_refuses_a_bad_value_and_stamps_every_valid_one_alike(tmp_path):
    from dynocc.stages import check_config

    stamps = []
    for overrides in (["experiment=tiny"], ["experiment=tiny", "data.sim.num_segments=5"]):
        check_config.run(compose_conf(overrides), output_dir=tmp_path)
        stamps.append((tmp_path / "metrics" / check_config.STAMP).read_bytes())
    assert stamps[0] == stamps[1], "a valid change must not touch the stamp the stages depend on"
    (tmp_path / "metrics" / check_config.STAMP).unlink()
    with pytest.raises(ConfigError, match="frames_per_segment"):
        check_config.run(
            compose_conf(["experiment=tiny", "data.sim.frames_per_segment=3"]), output_dir=tmp_path
        )
    assert not (tmp_path / "metrics" / check_config.STAMP).exists()


def test_every_dvc_stage_runs_after_check_config():
    """DVC removes a stage's outputs before its command runs: the configuration check must
    come first on every path through the pipeline. The root stages depend on its stamp;
    every other stage reads the grid store (``data/grids``) or an ablation metric, so it
    runs after ``preprocess``."""
    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    stamp = "metrics/config_check.json"
    check = stages["check_config"]
    assert check["outs"] == [{stamp: {"cache": False}}]
    assert check["params"] == [{"params.yaml": None}], "it checks every parameter"
    for root in ("simulate", "preprocess"):
        assert stamp in stages[root]["deps"], f"{root} does not wait for check_config"
    for name, stage in stages.items():
        if name in ("check_config", "simulate", "preprocess"):
            continue
        deps = stage.get("do", stage)["deps"]
        after_preprocess = "data/grids" in deps or all(
            dep.startswith("metrics/segmenter_ablation/") for dep in deps if dep.startswith("m")
        )
        assert after_preprocess, f"{name} might run before check_config"
