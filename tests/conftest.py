"""Shared fixtures: a scratch working directory and a throw-away MLflow store per test."""

from __future__ import annotations

from pathlib import Path

import pytest
from scratch import enter_scratch_checkout

REPO_ROOT = Path(__file__).resolve().parents[1]

# The longest files, longest first, ahead of the others: ``--dist loadfile`` hands the files
# to the workers in collection order (:func:`pytest_configure`), so a long file handed out
# late would run on its own at the end while the other worker waits.
LONGEST_FILES = (
    "test_tiny_pipeline.py",
    "test_runtime.py",
    "test_faults.py",
    "test_stages.py",
    "test_learnability.py",
    "test_pipelines.py",
    "test_segmenter.py",
    "test_sim_streets.py",
)


def pytest_configure(config: pytest.Config) -> None:
    """Keep the collection order (below) when xdist hands out files: by default it would
    hand out the files with the most tests first, whatever they cost."""
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The items of :data:`LONGEST_FILES` first, each file's in their own order."""
    rank = {name: index for index, name in enumerate(LONGEST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Run the test in ``tmp_path`` as if it were a checkout (it holds a dvc.yaml)."""
    return enter_scratch_checkout(tmp_path, monkeypatch)


@pytest.fixture
def tiny_sim_overrides() -> list[str]:
    """A world and sensor small enough for a stage test to run in seconds: the tiny
    experiment (``conf/experiment/tiny.yaml``), the same a person runs by hand."""
    return ["experiment=tiny"]
