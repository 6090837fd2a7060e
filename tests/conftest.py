"""Shared fixtures: a scratch working directory and a throw-away MLflow store per test."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Run the test in ``tmp_path`` as if it were a checkout (it holds a dvc.yaml)."""
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    monkeypatch.chdir(tmp_path)
    for name in ("DVC_ROOT", "DVC_EXP_NAME", "DVC_EXP_BASELINE_REV"):
        monkeypatch.delenv(name, raising=False)
    return tmp_path


@pytest.fixture
def tiny_sim_overrides() -> list[str]:
    """A world and sensor small enough for a stage test to run in seconds."""
    return [
        "data.sim.num_segments=2",
        "data.sim.frames_per_segment=3",
        "data.sim.world.warmup_s=2.0",
        "data.sim.lidar.num_beams=16",
        "data.sim.lidar.azimuth_steps=256",
        "data.sim.world.blocks_x=2",
        "data.sim.world.blocks_y=2",
        "data.sim.world.num_moving_vehicles=6",
        "data.sim.world.num_parked_vehicles=6",
        "data.sim.world.num_pedestrians=8",
        "data.sim.world.num_cyclists=2",
        "simulate.num_workers=1",
        "simulate.figure_frame=1",
    ]
