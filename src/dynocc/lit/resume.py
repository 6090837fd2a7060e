"""Exact resume of a training stage: a checkpoint per epoch that carries everything the next
epoch depends on, and that only the configuration that wrote it may resume.

``resume_callbacks(checkpoint_dir, name, fingerprint)`` gives the two callbacks a stage
adds to its Trainer:

* a ``ModelCheckpoint`` that writes ``<checkpoint_dir>/<name>.ckpt`` at the end of every
  epoch (Lightning stores the weights, the optimiser and scheduler states, the epoch and
  step counters and the other callbacks' states, such as the best checkpoint so far);
* :class:`ResumeState`, which adds the random states (torch, numpy, Python: they decide
  the data order, the augmentations, dropout and scheduled sampling) and the fingerprint of
  the configuration, and restores the random states when Lightning resumes from the file.

:func:`check_resumable` refuses a file written by another configuration (one line,
:class:`dynocc.errors.CheckpointError`), before Lightning reads it.

A run stopped in the middle of an epoch (``kill -9``, SIGTERM) resumes from the end of the
last whole epoch and repeats the interrupted one exactly, so a resumed run ends with the
same weights and metrics as one that was never interrupted.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.callbacks import Callback

from dynocc.errors import CheckpointError
from dynocc.lit.checkpoints import PortableCheckpoint, read_checkpoint

STATE_KEY = "dynocc_resume"


def _numpy_state() -> dict[str, Any]:
    kind, keys, position, has_gauss, gauss = np.random.get_state()
    return {
        "kind": str(kind),
        "keys": torch.from_numpy(np.asarray(keys, np.int64)),
        "position": int(position),
        "has_gauss": int(has_gauss),
        "gauss": float(gauss),
    }


def _set_numpy_state(state: dict[str, Any]) -> None:
    np.random.set_state(
        (
            state["kind"],
            state["keys"].numpy().astype(np.uint32),
            state["position"],
            state["has_gauss"],
            state["gauss"],
        )
    )


class ResumeState(Callback):
    """Store the random states and the configuration's fingerprint in every checkpoint;
    restore the random states when training resumes from one."""

    def __init__(self, fingerprint: str):
        self.fingerprint = fingerprint

    def on_save_checkpoint(
        self, trainer: L.Trainer, module: L.LightningModule, checkpoint: dict
    ) -> None:
        version, python_state, gauss = random.getstate()
        checkpoint[STATE_KEY] = {
            "fingerprint": self.fingerprint,
            "torch": torch.get_rng_state(),
            "numpy": _numpy_state(),
            "python": {"version": version, "state": list(python_state), "gauss": gauss},
        }

    def on_load_checkpoint(
        self, trainer: L.Trainer, module: L.LightningModule, checkpoint: dict
    ) -> None:
        state = checkpoint.get(STATE_KEY)
        if state is None:
            return
        torch.set_rng_state(state["torch"])
        _set_numpy_state(state["numpy"])
        python = state["python"]
        random.setstate((python["version"], tuple(python["state"]), python["gauss"]))


def resume_callbacks(checkpoint_dir: Path | str, name: str, fingerprint: str) -> list[Callback]:
    """The per-epoch resumable checkpoint ``<checkpoint_dir>/<name>.ckpt`` and its state."""
    return [
        PortableCheckpoint(
            dirpath=checkpoint_dir,
            filename=name,
            monitor=None,
            save_top_k=1,
            every_n_epochs=1,
            save_on_train_epoch_end=True,
            enable_version_counter=False,
        ),
        ResumeState(fingerprint),
    ]


def check_resumable(path: Path | str, fingerprint: str, setting: str) -> dict:
    """The resumable checkpoint at ``path`` if this configuration (``fingerprint``) wrote
    it; :class:`CheckpointError` otherwise, naming ``setting`` (the key that turns resuming
    off) so that the user can start afresh."""
    checkpoint = read_checkpoint(path)
    state = checkpoint.get(STATE_KEY)
    if not isinstance(state, dict) or "fingerprint" not in state:
        raise CheckpointError(
            f"checkpoint {path} is not a resumable dynocc checkpoint: delete it or set {setting}=false"
        )
    if state["fingerprint"] != fingerprint:
        raise CheckpointError(
            f"checkpoint {path} was written by another configuration (fingerprint "
            f"{state['fingerprint']}, this one {fingerprint}): delete it or set {setting}=false"
        )
    return checkpoint


__all__ = ["STATE_KEY", "ResumeState", "check_resumable", "resume_callbacks"]
