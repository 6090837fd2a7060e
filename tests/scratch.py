"""A scratch folder standing in for a checkout, for tests that run stages, and the
overrides of a composition with short segments."""

from __future__ import annotations

from pathlib import Path

import pytest

# Overrides for a composition of segments a few frames long (a test that only simulates):
# the schema refuses RGM offsets a segment is too short for (data.sim.frames_per_segment
# must exceed every offset), so such a test reads offset 1 only.
SHORT_SEGMENTS = ("preprocess.rgm_offsets=[1]", "segmenter.rgm_offsets=[1]")


def enter_scratch_checkout(root: Path, patch: pytest.MonkeyPatch) -> Path:
    """Make ``root`` stand in for a checkout (it holds a dvc.yaml) and the working directory,
    with no DVC experiment in the environment; undone when ``patch`` is."""
    (root / "dvc.yaml").write_text("stages: {}\n")
    patch.chdir(root)
    for name in ("DVC_ROOT", "DVC_EXP_NAME", "DVC_EXP_BASELINE_REV"):
        patch.delenv(name, raising=False)
    return root
