"""Outputs that cannot be written are one line naming the path and the cause (exit status 5)
and leave nothing half-written; checkpoints hold no machine path, so the same run in two
folders gives the same bytes.

Tests run as root, which ignores file permissions: a read-only folder and a full disk are
made by raising their errno from the os functions the writers call."""

from __future__ import annotations

import errno
import os
import tempfile

import lightning as L
import numpy as np
import pytest
import torch

from dynocc import io
from dynocc.errors import OUTPUT_EXIT_CODE, OutputError


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


def test_a_path_through_a_file_is_one_line_naming_the_path(tmp_path):
    (tmp_path / "data").write_text("a file where a folder should be")
    target = tmp_path / "data" / "sim" / "manifest.json"
    with pytest.raises(OutputError) as caught:
        io.write_json(target, {"segments": 3})
    message = str(caught.value)
    assert message == f"cannot write {target}: a part of the path is a file, not a folder"
    assert "\n" not in message
    assert (tmp_path / "data").read_text() == "a file where a folder should be"


def test_a_folder_where_the_file_should_be(tmp_path):
    (tmp_path / "eval.json").mkdir()
    with pytest.raises(OutputError, match=r"eval.json: it is a folder"):
        io.write_json(tmp_path / "eval.json", {})
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize(
    ("code", "cause"),
    [(errno.EACCES, "permission denied"), (errno.EROFS, "read-only file system")],
)
def test_a_read_only_folder_names_the_path_and_keeps_the_old_file(
    tmp_path, monkeypatch, code, cause
):
    target = tmp_path / "metrics.json"
    target.write_text("old\n")

    def refuse(*args, **kwargs):
        raise PermissionError(code, os.strerror(code), str(tmp_path))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(OutputError) as caught:
        io.write_text(target, "new\n")
    assert str(caught.value) == f"cannot write {target}: {cause}"
    assert caught.value.errno == code
    assert target.read_text() == "old\n"


def test_a_full_disk_leaves_the_old_file_and_no_temp_file(tmp_path, monkeypatch):
    target = tmp_path / "grids.npz"
    io.save_npz(target, occupancy=np.zeros((4, 4), np.uint8))
    before = target.read_bytes()

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np.lib.format, "write_array", full)
    with pytest.raises(OutputError, match=r"grids.npz: no space left on device"):
        io.save_npz(target, occupancy=np.ones((4, 4), np.uint8))
    assert target.read_bytes() == before
    assert _leftovers(tmp_path) == []


def test_an_error_that_is_not_about_the_output_is_left_alone(tmp_path):
    with pytest.raises(FileNotFoundError):
        io.atomic_copy(tmp_path / "missing.ckpt", tmp_path / "copy.ckpt")
    assert _leftovers(tmp_path) == []


def test_the_stage_entry_turns_an_output_error_into_one_line_and_exit_5(workdir, capsys):
    from dynocc.config.compose import compose_conf
    from dynocc.stages import hydra_entry

    (workdir / "metrics").write_text("")
    target = workdir / "metrics" / "eval.json"

    def stage(cfg, sweep=None, output_dir=None):
        io.write_json(target, {})

    with pytest.raises(SystemExit) as exited:
        hydra_entry(stage, compose_conf(["tracking.enabled=false"]))
    assert exited.value.code == OUTPUT_EXIT_CODE == 5
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (
        f"dynocc: output error: cannot write {target}: a part of the path is a file, not a folder"
    )


def test_a_checkpoint_rewrite_on_a_full_disk_keeps_the_checkpoint(tmp_path, monkeypatch):
    from dynocc.lit.checkpoints import write_checkpoint

    path = tmp_path / "best.ckpt"
    write_checkpoint(path, {"state_dict": {}, "hyper_parameters": {"a": 1}})
    before = path.read_bytes()

    def full(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(type(path), "write_bytes", full)
    with pytest.raises(OutputError, match="best.ckpt: no space left on device"):
        write_checkpoint(path, {"state_dict": {}, "hyper_parameters": {"a": 2}})
    assert path.read_bytes() == before
    assert _leftovers(tmp_path) == []


# --------------------------------------------------------------------- portable checkpoints


class TinyModule(L.LightningModule):
    def __init__(self, lr: float = 0.1):
        super().__init__()
        self.save_hyperparameters()
        self.layer = torch.nn.Linear(3, 1)

    def training_step(self, batch, batch_idx):
        x, y = batch
        return torch.nn.functional.mse_loss(self.layer(x), y)

    def validation_step(self, batch, batch_idx):
        x, y = batch
        self.log("val/mse", torch.nn.functional.mse_loss(self.layer(x), y))

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=self.hparams.lr)


def _loader():
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(16, 3, generator=generator)
    data = torch.utils.data.TensorDataset(x, x.sum(dim=1, keepdim=True))
    return torch.utils.data.DataLoader(data, batch_size=4)


def _fit(folder, epochs=2, resume_from=None):
    """Train TinyModule with the stages' checkpoint callbacks; checkpoints in ``folder``."""
    from dynocc.lit.checkpoints import PortableCheckpoint
    from dynocc.lit.resume import resume_callbacks

    L.seed_everything(0, workers=True)
    best = PortableCheckpoint(
        dirpath=folder, filename="best", monitor="val/mse", enable_version_counter=False
    )
    trainer = L.Trainer(
        max_epochs=epochs,
        accelerator="cpu",
        logger=False,
        callbacks=[best, *resume_callbacks(folder, "last", "fingerprint")],
        enable_progress_bar=False,
        enable_model_summary=False,
        deterministic=True,
        default_root_dir=folder,
    )
    trainer.fit(TinyModule(), _loader(), _loader(), ckpt_path=resume_from, weights_only=True)
    return best


def test_the_same_run_in_two_folders_gives_byte_identical_checkpoints(tmp_path):
    first, second = tmp_path / "clone_a" / "models", tmp_path / "elsewhere" / "b" / "models"
    _fit(first)
    _fit(second)
    for name in ("best.ckpt", "last.ckpt"):
        data = (first / name).read_bytes()
        assert data == (second / name).read_bytes(), name
        assert str(tmp_path).encode() not in data  # no machine path anywhere in the file
    state = torch.load(first / "last.ckpt", weights_only=True)
    saved = [v for k, v in state["callbacks"].items() if k.startswith("ModelCheckpoint")]
    assert {s["dirpath"] for s in saved} == {"."}
    assert {s["best_model_path"] for s in saved} == {"best.ckpt", "last.ckpt"}


def test_resuming_from_a_moved_checkpoint_restores_the_best_in_the_new_folder(tmp_path):
    import shutil

    _fit(tmp_path / "a")
    moved = tmp_path / "b"
    shutil.copytree(tmp_path / "a", moved)
    best = _fit(moved, epochs=3, resume_from=str(moved / "last.ckpt"))
    assert best.best_model_path.startswith(str(moved))
    assert set(best.best_k_models) <= {str(moved / "best.ckpt")}
    assert torch.load(moved / "last.ckpt", weights_only=True)["epoch"] == 2


def test_a_full_disk_met_by_a_library_write_is_one_line_too(workdir, capsys):
    from dynocc.config.compose import compose_conf
    from dynocc.stages import hydra_entry

    def stage(cfg, sweep=None, output_dir=None):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "mlartifacts/1/sweep.png")

    with pytest.raises(SystemExit) as exited:
        hydra_entry(stage, compose_conf(["tracking.enabled=false"]))
    assert exited.value.code == OUTPUT_EXIT_CODE
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1] == (
        "dynocc: output error: mlartifacts/1/sweep.png: no space left on device"
    )
