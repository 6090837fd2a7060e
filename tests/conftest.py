"""Shared fixtures: a scratch working directory and a throw-away MLflow store per test."""

from __future__ import annotations

from pathlib import Path

import pytest
from scratch import enter_scratch_checkout

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Run the test in ``tmp_path`` as if it were a checkout (it holds a dvc.yaml)."""
    return enter_scratch_checkout(tmp_path, monkeypatch)


@pytest.fixture
def tiny_sim_overrides() -> list[str]:
    """A world and sensor small enough for a stage test to run in seconds: the tiny
    experiment (``conf/experiment/tiny.yaml``), the same a person runs by hand."""
    return ["experiment=tiny"]
