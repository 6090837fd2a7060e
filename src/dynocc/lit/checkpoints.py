"""Reading checkpoints without running code from them.

Every checkpoint the project reads goes through :func:`read_checkpoint`: ``torch.load`` with
``weights_only=True``, which unpickles tensors and plain containers only (dict, list, tuple,
str, numbers, None), so a crafted file cannot call ``os.system`` or import anything. The
project's checkpoints hold nothing else: Lightning's own fields, the state dict, the
optimiser and scheduler states, and the hyper-parameters, which the modules keep to plain
values.

Any failure (missing, empty, truncated or random bytes, a refused object, a file that is not
a Lightning checkpoint, weights of another shape) is a :class:`dynocc.errors.CheckpointError`
with one line naming the file, which the stage entries turn into exit status 3.

Every checkpoint the project writes goes through :class:`PortableCheckpoint`: the file
appears complete or not at all (temp file, then rename), a write that fails (read-only
folder, full disk, a path through a file) is one :class:`dynocc.errors.OutputError`, and
the callback state stored in the file names its checkpoints relative to their folder, so
the same run in two folders gives byte-identical checkpoints (and the same DVC hashes).
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any, TypeVar
from weakref import proxy

import lightning as L
import torch
from lightning.pytorch.callbacks import ModelCheckpoint

from dynocc.errors import CheckpointError

REQUIRED_KEYS = ("state_dict", "hyper_parameters")
ModuleT = TypeVar("ModuleT", bound=L.LightningModule)


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def read_checkpoint(path: Path | str) -> dict[str, Any]:
    """The checkpoint at ``path`` as a dict, loaded with ``weights_only=True`` onto the CPU.

    Raises :class:`CheckpointError` (one line, naming ``path``) if it is missing or empty,
    unreadable (truncated, random bytes), holds an object other than tensors and plain
    containers (the load refuses it and nothing of it runs), or lacks ``state_dict`` or
    ``hyper_parameters``.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        # The weights-only unpickler names what it stopped at: a global (an import or a
        # callable: refused) or an unknown operand (bytes that are no pickle: corrupt).
        lines = [line.strip() for line in str(error).splitlines() if line.strip()]
        refused = next((line for line in lines if "global" in line.lower()), None)
        if refused is not None:
            raise CheckpointError(
                f"checkpoint {path} refused: it holds an object that is not a tensor or a "
                f"plain container, and dynocc never runs code from a checkpoint ({refused})"
            ) from None
        detail = next(
            (line for line in lines if "unsupported" in line.lower()), lines[0] if lines else ""
        )
        raise CheckpointError(f"checkpoint {path} is corrupt: {detail}") from None
    except Exception as error:  # noqa: BLE001 - bytes that are no checkpoint fail in any way
        # (seen: RuntimeError, EOFError, ValueError, BadZipFile, KeyError, and IndexError from
        # the weights-only unpickler on random bytes)
        raise CheckpointError(
            f"checkpoint {path} is not readable (truncated or not a checkpoint): {_first_line(error)}"
        ) from None
    if not isinstance(state, dict) or not all(key in state for key in REQUIRED_KEYS):
        raise CheckpointError(
            f"checkpoint {path} is not a dynocc Lightning checkpoint "
            f"(it needs the keys {list(REQUIRED_KEYS)})"
        )
    return state


def module_from_checkpoint(
    module_class: type[ModuleT], path: Path | str, **overrides: Any
) -> ModuleT:
    """A ``module_class`` built from a checkpoint's hyper-parameters (``overrides`` win) and
    loaded with its weights, strictly: in eval mode on the CPU. The safe counterpart of
    Lightning's ``load_from_checkpoint``.

    Raises :class:`CheckpointError` when the hyper-parameters do not build the class or the
    weights do not fit it (another width, another family)."""
    state = read_checkpoint(path)
    hyper_parameters = {**dict(state["hyper_parameters"]), **overrides}
    try:
        module = module_class(**hyper_parameters)
    except (TypeError, ValueError, KeyError) as error:
        raise CheckpointError(
            f"checkpoint {path} does not describe a {module_class.__name__}: {_first_line(error)}"
        ) from None
    try:
        module.load_state_dict(state["state_dict"], strict=True)
    except (RuntimeError, KeyError, TypeError) as error:
        raise CheckpointError(
            f"checkpoint {path}: its weights do not fit the {module_class.__name__} its "
            f"hyper-parameters describe: {_first_line(error)}"
        ) from None
    return module.eval()


# The ModelCheckpoint state fields that name files (a path, or a dict keyed by paths).
PATH_FIELDS = ("best_model_path", "kth_best_model_path", "last_model_path")
PORTABLE_DIRPATH = "."


class PortableCheckpoint(ModelCheckpoint):
    """Lightning's ``ModelCheckpoint`` that writes atomically and stores no machine path.

    Its state inside every checkpoint names files relative to ``dirpath`` (``best.ckpt``,
    not ``/home/me/clone/models/.../best.ckpt``) and ``dirpath`` as ``"."``; loading the
    state joins them to this callback's own folder again, so resuming keeps the best
    checkpoint so far. A failed write leaves the previous file and raises
    :class:`dynocc.errors.OutputError` naming the path and the cause."""

    @property
    def state_key(self) -> str:
        """Lightning's own key (``ModelCheckpoint{...}``), so checkpoints written by a plain
        ``ModelCheckpoint`` resume into this one and back."""
        return super().state_key.replace(type(self).__qualname__, "ModelCheckpoint", 1)

    def _relative(self, path: str) -> str:
        if not path or not self.dirpath:
            return path
        relative = os.path.relpath(path, self.dirpath)
        return Path(path).name if relative.startswith("..") else relative

    def _absolute(self, path: str) -> str:
        if not path or not self.dirpath or os.path.isabs(path):
            return path
        return os.path.join(self.dirpath, path)

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        for field in PATH_FIELDS:
            state[field] = self._relative(state.get(field) or "")
        state["best_k_models"] = {
            self._relative(path): score for path, score in state["best_k_models"].items()
        }
        state["dirpath"] = PORTABLE_DIRPATH
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        state = dict(state_dict)
        if state.get("dirpath") == PORTABLE_DIRPATH:
            for field in PATH_FIELDS:
                if field in state:
                    state[field] = self._absolute(state[field])
            state["best_k_models"] = {
                self._absolute(path): score
                for path, score in state.get("best_k_models", {}).items()
            }
            state["dirpath"] = self.dirpath
        super().load_state_dict(state)

    def _save_checkpoint(self, trainer: L.Trainer, filepath: str) -> None:
        from dynocc import io

        if trainer.is_global_zero:  # only rank zero writes; every rank joins the barrier
            with io.atomic_path(filepath) as tmp:
                trainer.save_checkpoint(tmp, self.save_weights_only)
        else:
            trainer.save_checkpoint(filepath, self.save_weights_only)
        self._last_global_step_saved = trainer.global_step
        self._last_checkpoint_saved = filepath
        if trainer.is_global_zero:
            for logger in trainer.loggers:
                logger.after_save_checkpoint(proxy(self))


def write_checkpoint(path: Path | str, state: dict[str, Any]) -> None:
    """Write a checkpoint dict with ``torch.save``, atomically; an
    :class:`dynocc.errors.OutputError` naming ``path`` when it cannot be written. The bytes
    depend on ``state`` only (the archive's inner name is fixed)."""
    import io as bytes_io

    from dynocc import io

    buffer = bytes_io.BytesIO()
    torch.save(state, buffer)
    with io.atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getvalue())


__all__ = [
    "CheckpointError",
    "PortableCheckpoint",
    "module_from_checkpoint",
    "read_checkpoint",
    "write_checkpoint",
]
