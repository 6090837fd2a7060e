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
    """A world and sensor small enough for a stage test to run in seconds: the tiny
    experiment (``conf/experiment/tiny.yaml``), the same a person runs by hand."""
    return ["experiment=tiny"]
