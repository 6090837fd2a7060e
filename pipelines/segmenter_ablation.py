"""Stage `segmenter_ablation`: the RGM time-offset ablation table and bar plot.

By hand (composes conf/):   python pipelines/segmenter_ablation.py tracking.enabled=false
From dvc.yaml:              python pipelines/segmenter_ablation.py --config-dir . --config-name params ...
"""

import hydra
from omegaconf import DictConfig

from dynocc.config.compose import check_command_line
from dynocc.stages import hydra_entry, segmenter_ablation


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    hydra_entry(segmenter_ablation.run, cfg)


if __name__ == "__main__":
    check_command_line()
    main()
