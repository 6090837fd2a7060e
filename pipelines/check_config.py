"""Stage `check_config`: validate the whole configuration before any stage removes outputs.

By hand (composes conf/):   python pipelines/check_config.py data.sim.num_segments=4
From dvc.yaml:              python pipelines/check_config.py --config-dir . --config-name params ...
"""

import hydra
from omegaconf import DictConfig

from dynocc.config.compose import check_command_line
from dynocc.stages import check_config, hydra_entry


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    hydra_entry(check_config.run, cfg)


if __name__ == "__main__":
    check_command_line()
    main()
