"""Stage `train_predictor`: one occupancy predictor, mode 1 (t+1) then mode 2 (recursive).

By hand (composes conf/):   python pipelines/train_predictor.py predictor.family=prednet predictor.name=prednet
Sweep:                      python pipelines/train_predictor.py -m predictor.mask_source=gt,predicted,none
From dvc.yaml:              python pipelines/train_predictor.py --config-dir . --config-name params ...
"""

import hydra
from omegaconf import DictConfig

from dynocc.config.compose import check_command_line
from dynocc.stages import hydra_entry, train_predictor


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    hydra_entry(train_predictor.run, cfg)


if __name__ == "__main__":
    check_command_line()
    main()
