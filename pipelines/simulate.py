"""Stage `simulate`: the simulated urban LiDAR world, archived as frame records.

By hand (composes conf/):   python pipelines/simulate.py data.sim.num_segments=4
Sweep:                      python pipelines/simulate.py -m seed=0,1 [hydra/launcher=joblib]
From dvc.yaml:              python pipelines/simulate.py --config-dir . --config-name params ...
"""

import hydra
from omegaconf import DictConfig

from dynocc.config.compose import check_command_line
from dynocc.stages import hydra_entry, simulate


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    hydra_entry(simulate.run, cfg)


if __name__ == "__main__":
    check_command_line()
    main()
