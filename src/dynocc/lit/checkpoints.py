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
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any, TypeVar

import lightning as L
import torch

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


__all__ = ["CheckpointError", "module_from_checkpoint", "read_checkpoint"]
