"""Stage `evaluate`: every trained predictor and the trivial baselines on the test windows;
writes metrics/eval.json, the per-horizon plots and reports/results.md.

By hand (composes conf/):   python pipelines/evaluate.py evaluate.models=[prednet]
From dvc.yaml:              python pipelines/evaluate.py --config-dir . --config-name params ...
"""

import hydra
from omegaconf import DictConfig

from dynocc.config.compose import check_command_line
from dynocc.stages import evaluate, hydra_entry


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    hydra_entry(evaluate.run, cfg)


if __name__ == "__main__":
    check_command_line()
    main()
