"""Checkpoints are read without running code from them, and every broken one is refused with
one line naming it (:mod:`dynocc.lit.checkpoints`)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from dynocc.errors import INPUT_ERRORS, CheckpointError
from dynocc.lit.checkpoints import module_from_checkpoint, read_checkpoint
from dynocc.lit.segmenter import SegmenterModule


class Payload:
    """Unpickling this runs ``touch <marker>``: the attack a checkpoint can carry."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def save_segmenter(path: Path, width: float = 0.125) -> dict:
    """A real Lightning-layout checkpoint of a tiny segmenter."""
    torch.manual_seed(0)
    module = SegmenterModule(in_channels=2, width=width, log_figures=False)
    state = {
        "state_dict": module.state_dict(),
        "hyper_parameters": dict(module.hparams),
        "epoch": 3,
        "pytorch-lightning_version": "2.6.6",
    }
    torch.save(state, path)
    return state


def craft(path: Path, marker: Path, valid: dict | None = None) -> None:
    """A checkpoint whose unpickling runs the payload; ``valid``: a real checkpoint that also
    carries it (it would load and work under ``weights_only=False``)."""
    state = dict(valid) if valid is not None else {"state_dict": {}, "hyper_parameters": {}}
    state["hyper_parameters"] = {**state["hyper_parameters"], "note": Payload(marker)}
    torch.save(state, path)


def test_the_payload_is_real_under_an_unsafe_load(tmp_path):
    """Guard for the tests below: the crafted file does run code when unpickled unsafely."""
    marker = tmp_path / "ran"
    craft(tmp_path / "evil.ckpt", marker)
    torch.load(tmp_path / "evil.ckpt", weights_only=False)
    assert marker.exists()


@pytest.mark.parametrize("valid", [False, True], ids=["bare", "inside-a-valid-checkpoint"])
def test_a_crafted_checkpoint_is_refused_and_its_payload_never_runs(tmp_path, valid):
    marker = tmp_path / "ran"
    good = save_segmenter(tmp_path / "good.ckpt") if valid else None
    craft(tmp_path / "evil.ckpt", marker, good)
    with pytest.raises(CheckpointError, match=r"evil\.ckpt refused") as error:
        module_from_checkpoint(SegmenterModule, tmp_path / "evil.ckpt")
    assert "\n" not in str(error.value)
    assert not marker.exists(), "the payload ran"
    assert isinstance(error.value, INPUT_ERRORS), "a stage exits with status 3"


def test_a_real_checkpoint_round_trips_exactly(tmp_path):
    state = save_segmenter(tmp_path / "good.ckpt")
    module = module_from_checkpoint(SegmenterModule, tmp_path / "good.ckpt")
    assert not module.training
    for key, value in state["state_dict"].items():
        torch.testing.assert_close(module.state_dict()[key], value, rtol=0, atol=0)
    assert read_checkpoint(tmp_path / "good.ckpt")["epoch"] == 3
    overridden = module_from_checkpoint(
        SegmenterModule, tmp_path / "good.ckpt", decision_threshold=0.3
    )
    assert overridden.hparams.decision_threshold == 0.3


@pytest.mark.parametrize(
    "damage, message",
    [
        ("missing", "does not exist"),
        ("empty", "is empty"),
        ("truncated", "is not readable"),
        ("random", "is not readable|is corrupt"),
        ("not-lightning", "not a dynocc Lightning checkpoint"),
        ("wrong-width", "weights do not fit"),
        ("wrong-hparams", "does not describe a SegmenterModule"),
    ],
)
def test_a_broken_checkpoint_is_one_line_naming_the_file(tmp_path, damage, message):
    path = tmp_path / "model.ckpt"
    state = save_segmenter(tmp_path / "good.ckpt")
    data = (tmp_path / "good.ckpt").read_bytes()
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "random":
        path.write_bytes(os.urandom(4096))
    elif damage == "not-lightning":
        torch.save({"weights": torch.zeros(3)}, path)
    elif damage == "wrong-width":
        wider = save_segmenter(tmp_path / "wide.ckpt", width=0.25)
        torch.save({**wider, "hyper_parameters": state["hyper_parameters"]}, path)
    elif damage == "wrong-hparams":
        torch.save({**state, "hyper_parameters": {"in_channels": 2, "depth": 7}}, path)
    with pytest.raises(CheckpointError, match=message) as error:
        module_from_checkpoint(SegmenterModule, path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)
