"""Compose ``conf/`` the way DVC does, and keep ``params.yaml`` in step with it.

python -m dynocc.config.compose            # print the composition as YAML
python -m dynocc.config.compose --write    # rewrite params.yaml (what `dvc exp run` does)
python -m dynocc.config.compose --check    # exit 1 if params.yaml differs from conf/
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml
from omegaconf import DictConfig, OmegaConf

from dynocc.tracking import repo_root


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
