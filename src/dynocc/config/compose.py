"""Compose ``conf/`` the way DVC does, and keep ``params.yaml`` in step with it.

python -m dynocc.config.compose            # print the composition as YAML
python -m dynocc.config.compose --write    # rewrite params.yaml (what `dvc exp run` does)
python -m dynocc.config.compose --check    # exit 1 if params.yaml differs from conf/
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import yaml
from omegaconf import DictConfig, OmegaConf

from dynocc.mlflow_runs import repo_root


def conf_dir() -> Path:
    """Absolute path of the repository's ``conf/``."""
    source_tree = Path(__file__).resolve().parents[3] / "conf"
    return source_tree if source_tree.is_dir() else repo_root() / "conf"


def compose_conf(overrides: list[str] | None = None, config_name: str = "config") -> DictConfig:
    """Compose ``conf/`` with Hydra's compose API (no ``hydra`` node), like DVC does."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(version_base="1.3", config_dir=str(conf_dir())):
            return compose(config_name=config_name, overrides=list(overrides or []))
    finally:
        GlobalHydra.instance().clear()


def composed_params(overrides: list[str] | None = None) -> dict:
    """The plain-data composition, as ``params.yaml`` holds it."""
    return OmegaConf.to_container(compose_conf(overrides), resolve=True)


def _leaf_keys(node: object, prefix: str = "") -> list[str]:
    if isinstance(node, dict):
        keys = [prefix.rstrip(".")] if prefix else []
        for key, value in node.items():
            keys += _leaf_keys(value, f"{prefix}{key}.")
        return keys
    return [prefix.rstrip(".")]


def unknown_override(argv: list[str]) -> str | None:
    """The message for the first ``key=value`` of a stage's command line whose key is not
    in the configuration (``None`` when all are known), with the closest known key. Hydra's
    own message for such a key ("To append to your config use +key=...") leads into a
    second error, since dynocc's schema has no free-form keys.

    Group choices (``experiment=tiny``, ``data=waymo_v2``, ``hydra/launcher=joblib``), Hydra's
    own keys and flags, and ``+`` / ``~`` overrides (their checks are the schema's) pass.
    Composition with the command line's group choices, so an experiment's own keys count.
    """
    import difflib

    groups = {p.name for p in conf_dir().iterdir() if p.is_dir()}
    choices, keys = [], []
    for arg in argv:
        if arg.startswith(("-", "+", "~")) or "=" not in arg:
            continue
        key = arg.split("=", 1)[0]
        if key.startswith("hydra") or "/" in key:
            continue
        (choices if key in groups else keys).append((key, arg))
    if not keys:
        return None
    try:
        known = _leaf_keys(composed_params([arg for _, arg in choices]))
    except Exception:  # a bad group choice: Hydra's own message says which
        return None
    for key, _ in keys:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]}?)" if close else ""
            return f"{key} is not a configuration key{hint}"
    return None


def check_command_line(argv: list[str] | None = None, script: str | None = None) -> None:
    """Exit with status 2 and one line if the command line names an unknown key, or if the
    configuration it composes sets a Hydra setting the stages do not take or a ``_target_``
    (:mod:`dynocc.config.hydra_settings`). A stage's ``__main__`` calls it before
    ``@hydra.main``: Hydra instantiates ``hydra.callbacks`` before the stage's code runs.

    ``argv``: the command line less the program (default ``sys.argv[1:]``); ``script``: the
    stage's file (default ``sys.argv[0]``), whose ``@hydra.main`` reads ``../conf``."""
    from dynocc.config.hydra_settings import hydra_settings_problem

    argv = sys.argv[1:] if argv is None else argv
    message = unknown_override(argv)
    if message is None:
        message = hydra_settings_problem(argv, os.path.abspath(script or sys.argv[0]))
    if message is not None:
        print(f"dynocc: configuration error: {message}", file=sys.stderr)
        sys.exit(2)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--write", action="store_true", help="rewrite params.yaml")
    parser.add_argument("--check", action="store_true", help="fail if params.yaml is stale")
    parser.add_argument("--params", type=Path, default=repo_root() / "params.yaml")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args(argv)
    params = composed_params(args.overrides)
    if args.check:
        current = yaml.safe_load(args.params.read_text()) if args.params.exists() else None
        if current != params:
            print(
                f"{args.params} is not the composition of conf/: run `make params`", file=sys.stderr
            )
            return 1
        return 0
    text = yaml.safe_dump(params, sort_keys=False)
    if args.write:
        from dynocc import io

        io.write_text(args.params, text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
