"""Stage ``check_config``: the whole configuration validated before any stage runs.

DVC removes a stage's outputs before it runs the stage's command, so a value that only the
stage itself would refuse (``dvc exp run -S data.sim.num_segments=0``) would cost the outputs
of the previous run. Every root stage of ``dvc.yaml`` depends on this stage's stamp and this
stage on every parameter, so DVC runs it first whenever a parameter changes: a bad value
fails here, with the project's one-line message (exit 2), before any output is removed.

The stamp's content does not depend on the values checked, so a valid change of a parameter
re-runs only this stage and the stages that track that parameter.
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from dynocc import io
from dynocc.config import validate_config

STAMP = "config_check.json"


def run(cfg: DictConfig | dict, sweep=None, output_dir: Path = Path(".")) -> dict[str, str]:
    """Validate ``cfg`` (schema, value ranges, cross-section checks; raises ``ConfigError``)
    and write the stamp ``<paths.metrics>/config_check.json``. ``sweep`` is unused: the
    check logs no MLflow run."""
    cfg = validate_config(cfg)
    stamp = {"configuration": "valid"}
    io.write_json(output_dir / cfg.paths.metrics / STAMP, stamp)
    return stamp
