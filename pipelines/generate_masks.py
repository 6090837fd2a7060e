"""Stage `generate_masks`: predicted dynamic masks for every frame of every split.

By hand (composes conf/):   python pipelines/generate_masks.py masks.batch_size=32
From dvc.yaml:              python pipelines/generate_masks.py --config-dir . --config-name params ...
"""

import hydra
from omegaconf import DictConfig

from dynocc.config.compose import check_command_line
from dynocc.stages import generate_masks, hydra_entry


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    hydra_entry(generate_masks.run, cfg)


if __name__ == "__main__":
    check_command_line()
    main()
