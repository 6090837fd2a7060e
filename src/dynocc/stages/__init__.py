"""One ``run(cfg)`` per DVC stage; ``pipelines/<stage>.py`` are thin Hydra apps over these."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig

from dynocc.config import ConfigError


def hydra_entry(run: Callable[..., Any], cfg: DictConfig) -> Any:
    """Run a stage from a Hydra app: bad config exits with status 2 and a one-line message."""
    from dynocc.tracking import hydra_sweep_context

    try:
        return run(cfg, sweep=hydra_sweep_context())
    except ConfigError as error:
        print(f"dynocc: configuration error: {error}", file=sys.stderr)
        sys.exit(2)
