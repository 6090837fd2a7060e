"""Stage `preprocess`: ground removal, SGM, RGM, evidential OGM, dynamic masks, splits.

By hand (composes conf/):   python pipelines/preprocess.py preprocess.ground_method=rings
Sweep:                      python pipelines/preprocess.py -m preprocess.alpha=0.8,0.9
From dvc.yaml:              python pipelines/preprocess.py --config-dir . --config-name params ...
"""

import hydra
from omegaconf import DictConfig

from dynocc.config.compose import check_command_line
from dynocc.stages import hydra_entry, preprocess


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    hydra_entry(preprocess.run, cfg)


if __name__ == "__main__":
    check_command_line()
    main()
