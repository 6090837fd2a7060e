"""Stage `train_segmenter`: SalsaNext on SGM + RGM, and the RGM-threshold baseline.

By hand (composes conf/):   python pipelines/train_segmenter.py segmenter.max_epochs=2
Sweep:                      python pipelines/train_segmenter.py -m "segmenter.rgm_offsets=[],[1],[2],[5],[1,2,5]"
From dvc.yaml:              python pipelines/train_segmenter.py --config-dir . --config-name params ...
"""

import hydra
from omegaconf import DictConfig

from dynocc.config.compose import check_command_line
from dynocc.stages import hydra_entry, train_segmenter


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    hydra_entry(train_segmenter.run, cfg)


if __name__ == "__main__":
    check_command_line()
    main()
