"""Only the Hydra settings the stages need, and no callable from configuration.

Hydra acts on its ``hydra`` node itself before a stage's code runs: it instantiates every
``hydra.callbacks`` entry (any importable callable, with arguments), configures logging
from ``hydra.job_logging`` (``logging.config.dictConfig``, whose ``()`` keys are callables
too) and sets ``hydra.job.env_set``. A ``params.yaml`` travels through git and ``dvc exp``
refs, so a stage checks, before ``@hydra.main`` runs, what Hydra would compose.

:func:`hydra_settings_problem` composes the stage's configuration the way ``@hydra.main``
does (same search path, primary config and overrides) with Hydra's composition only, which
instantiates nothing, and compares its ``hydra`` node with the one Hydra composes from its
own defaults and the accepted settings alone. Any difference outside :data:`HYDRA_SETTINGS`
is refused, wherever it came from (the primary config, a group file, a defaults list, the
command line); so is a ``_target_`` key anywhere in the job's configuration.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

# The hydra.* keys a configuration or command line may set: where a hand run or multirun
# writes (dvc.yaml sets hydra.run.dir=. and hydra.output_subdir=null), and whether a job
# changes into its folder.
HYDRA_SETTINGS = ("run.dir", "sweep.dir", "sweep.subdir", "output_subdir", "job.chdir")
# The Hydra config groups a command line may choose, and the options it may choose.
HYDRA_GROUP_CHOICES = {
    "hydra/job_logging": ("default", "stdout", "disabled", "none"),
    "hydra/hydra_logging": ("default", "disabled", "none"),
    "hydra/launcher": ("basic", "joblib"),
}
# Parts of the hydra node Hydra fills in from the composition itself (the choices, the
# overrides, the config's name and sources), not settings.
_COMPOSITION_RECORD = ("runtime", "overrides", "job.config_name", "job.override_dirname")
_TARGET = "_target_"


def _leaves(node: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(node, dict):
        if not node and prefix:
            yield prefix.rstrip("."), {}
        for key, value in node.items():
            yield from _leaves(value, f"{prefix}{key}.")
    else:
        yield prefix.rstrip("."), node


def _under(path: str, roots: tuple[str, ...]) -> bool:
    return any(path == root or path.startswith(f"{root}.") for root in roots)


def _setting_of(path: str) -> str:
    """The hydra key a leaf belongs to, as a person would name it (``hydra.callbacks``)."""
    parts = path.split(".")
    return "hydra." + ".".join(parts[:2] if parts[0] in ("job", "run", "sweep") else parts[:1])


def _override_problem(overrides: list[str]) -> tuple[str | None, list[str]]:
    """``(problem, accepted)``: the first refused Hydra override of the command line (or
    None) and the accepted ones, which the reference composition applies too."""
    accepted = []
    for override in overrides:
        key, _, value = override.lstrip("+~").partition("=")
        if key in HYDRA_GROUP_CHOICES:
            if value not in HYDRA_GROUP_CHOICES[key]:
                options = ", ".join(HYDRA_GROUP_CHOICES[key])
                return f"{key}={value} is not accepted (one of: {options})", accepted
            accepted.append(override)
        elif key.startswith("hydra.") and _under(key[len("hydra.") :], HYDRA_SETTINGS):
            accepted.append(override)
    return None, accepted


def _target_key(node: Any, prefix: str = "") -> str | None:
    if isinstance(node, dict):
        for key, value in node.items():
            path = f"{prefix}{key}"
            if key == _TARGET:
                return path
            found = _target_key(value, f"{path}.")
            if found is not None:
                return found
    elif isinstance(node, list):
        for index, value in enumerate(node):
            found = _target_key(value, f"{prefix}{index}.")
            if found is not None:
                return found
    return None


def _composer(script: str, config_path: str, config_dir: str | None):
    """Hydra's main composer for ``script``, with the search path ``@hydra.main`` builds."""
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_automatic_config_search_path, detect_task_name
    from hydra.core.config_search_path import SearchPathQuery

    search_path = create_automatic_config_search_path(script, None, config_path)
    if config_dir is not None:
        search_path.prepend(
            provider="command-line",
            path=f"file://{os.path.abspath(config_dir)}",
            anchor=SearchPathQuery(provider="schema"),
        )
    return Hydra.create_main_hydra2(
        task_name=detect_task_name(script, None), config_search_path=search_path
    )


def hydra_settings_problem(
    argv: list[str], script: str, config_path: str = "../conf", config_name: str = "config"
) -> str | None:
    """The message for the first Hydra setting or ``_target_`` the stage refuses, or None.

    ``argv``: the stage's command line less the program; ``script``: the stage's file;
    ``config_path`` / ``config_name``: its ``@hydra.main`` arguments. A command line that
    Hydra cannot compose gives None: Hydra's own message says why, before it acts on
    anything.
    """
    from hydra._internal.utils import get_args_parser
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode
    from omegaconf import OmegaConf

    args = get_args_parser().parse_args(argv)
    problem, accepted = _override_problem(list(args.overrides))
    if problem is not None:
        return problem
    mode = RunMode.MULTIRUN if args.multirun else RunMode.RUN
    GlobalHydra.instance().clear()
    try:
        hydra = _composer(script, args.config_path or config_path, args.config_dir)
        name = args.config_name or config_name
        cfg = hydra.compose_config(name, list(args.overrides), run_mode=mode)
        reference = hydra.compose_config(None, accepted, run_mode=mode)
    except Exception:  # Hydra reports it itself, before any callback
        return None
    finally:
        GlobalHydra.instance().clear()
    composed = OmegaConf.to_container(cfg, resolve=False)
    settings = dict(_leaves(composed.pop("hydra", {})))
    defaults = dict(_leaves(OmegaConf.to_container(reference.hydra, resolve=False)))
    for path, value in settings.items():
        if _under(path, HYDRA_SETTINGS + _COMPOSITION_RECORD) or defaults.get(path) == value:
            continue
        accepted_keys = ", ".join(f"hydra.{key}" for key in HYDRA_SETTINGS)
        return (
            f"{_setting_of(path)} is not a Hydra setting the stages accept (hydra.{path} is "
            f"set; only {accepted_keys} and the {', '.join(HYDRA_GROUP_CHOICES)} choices are)"
        )
    target = _target_key(composed)
    if target is not None:
        return f"{target}: a '{_TARGET}' key names a callable; the configuration takes none"
    return None
