"""Data sources as plug-ins: the registry finds every built-in source and its configuration,
unknown sources are named, and the manual's example reader (``docs/own-data.md``, "Writing a
reader") is found as one new file and runs through ``preprocess``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from dataset_writers import simulated
from manual_examples import code_block, scratch_plugin
from omegaconf import OmegaConf

from dynocc.config import ConfigError, validate_config
from dynocc.config.compose import compose_conf, composed_params
from dynocc.data.sources import (
    SourceError,
    has_dynamic_labels,
    open_segments,
    source_class,
    source_fingerprint,
    source_names,
    source_options,
)
from dynocc.stages import preprocess
from dynocc.store import grids as store

ROOT = Path(__file__).resolve().parents[1]
BUILT_IN = ("scan_folder", "semantickitti", "sim", "waymo_v2")


def test_every_built_in_source_is_registered_and_every_data_choice_composes():
    assert set(BUILT_IN) <= set(source_names())
    choices = sorted(p.stem for p in (ROOT / "conf" / "data").glob("*.yaml"))
    assert set(BUILT_IN) <= set(choices)
    for choice in choices:
        cfg = validate_config(compose_conf([f"data={choice}"]))
        assert cfg.data.source == choice, f"conf/data/{choice}.yaml picks another source"
        options_type = source_class(choice).options
        options = source_options(cfg.data)
        assert options is None if options_type is None else isinstance(options, options_type)
        assert cfg.data.sim.frames_per_segment > 0  # every choice keeps the simulator's keys


def test_an_unknown_source_is_named_with_the_registered_ones():
    with pytest.raises(SourceError, match=r"'nuscenes' is not a registered data source") as error:
        open_segments(OmegaConf.create({"source": "nuscenes", "root": "x"}))
    assert "registered: scan_folder, semantickitti, sim, waymo_v2" in str(error.value)
    with pytest.raises(ConfigError, match=r"data\.waymo_v2 is missing"):
        validate_config(compose_conf(["data.source=waymo_v2"]))


def test_the_simulator_source_reports_its_producers_fingerprint(tmp_path):
    cfg = OmegaConf.create({"source": "sim", "root": str(tmp_path)})
    with pytest.raises(SourceError, match=r"manifest\.json does not exist: run the simulate"):
        open_segments(cfg)
    assert source_fingerprint(cfg) is None
    (tmp_path / "manifest.json").write_text(json.dumps({"fingerprint": "f00d", "segments": []}))
    assert source_fingerprint(cfg) == "f00d" and open_segments(cfg) == []
    real = validate_config(compose_conf(["data=scan_folder", f"data.root={tmp_path}"]))
    assert source_fingerprint(real.data) is None


# ----------------------------------------------------------------- the manual's example


def manual_source_config() -> dict:
    """The YAML block of the manual's *Writing a reader* section (``conf/data/npz_sweeps.yaml``)."""
    return yaml.safe_load(code_block("own-data.md", "Writing a reader", "yaml"))


@pytest.fixture
def manual_source(tmp_path, monkeypatch):
    """The manual's example reader, as ``src/dynocc/data/sources/npz_sweeps.py`` would be."""
    code = code_block("own-data.md", "Writing a reader")
    registered = [("source", "npz_sweeps")]
    with scratch_plugin(tmp_path, monkeypatch, "source", "npz_sweeps", code, registered) as pkg:
        yield pkg


def _write_npz_sweeps(root: Path, frames) -> None:
    for segment in ("drive_a", "drive_b"):
        (root / segment).mkdir(parents=True)
        for k, frame in enumerate(frames):
            np.savez(
                root / segment / f"{k:04d}.npz",
                timestamp_us=frame.timestamp_us,
                points=frame.points,
                pose=frame.pose,
                sensor_origin=frame.sensor_origin,
            )


def test_the_manuals_source_is_found_as_one_new_file_and_runs_through_preprocess(
    manual_source, workdir
):
    assert "npz_sweeps" in source_names()
    frames, _ = simulated(4)
    root = workdir / "sweeps"
    _write_npz_sweeps(root, frames)
    params = composed_params(
        ["preprocess.num_workers=1", "preprocess.figure_frame=1", "tracking.enabled=false"]
    )
    config = manual_source_config()
    assert config.pop("defaults") == ["sim", "_self_"]
    params["data"].update({**config, "root": str(root)})
    cfg = validate_config(params)
    first, second = open_segments(cfg.data)
    assert (first.name, second.name, first.num_frames) == ("drive_a", "drive_b", 4)
    assert not has_dynamic_labels(first)
    for original, frame in zip(frames, first):
        assert frame.timestamp_us == original.timestamp_us
        np.testing.assert_array_equal(frame.points, original.points)
        np.testing.assert_array_equal(frame.pose, original.pose)
    with pytest.raises(ConfigError, match=r"data\.npz_sweeps\.patern"):
        validate_config({**params, "data": {**params["data"], "npz_sweeps": {"patern": "*"}}})

    metrics = preprocess.run(params)
    manifest = store.read_manifest(workdir / "data/grids/manifest.json")
    assert manifest["source"] == "npz_sweeps" and metrics["frames"] == 8
    assert [(s["name"], s["dynamic_labels"]) for s in manifest["segments"]] == [
        ("drive_a", False),
        ("drive_b", False),
    ]
