"""Online use: replay one segment of any source through the streaming forecaster
(dynocc.runtime), with a live latency line, optionally a rerun viewer, recording or GIF.
Not a DVC stage: it reads the pipeline's models and writes only what it is asked to, each
output checked before the first sweep (exit status 5: one that cannot be written; 2: a viewer
that cannot be shown) and left whole or not at all.

  python pipelines/stream.py                                   # the first simulated segment
  python pipelines/stream.py stream.realtime=true stream.gif=outputs/stream.gif
  python pipelines/stream.py stream.viewer=true    # rerun on 127.0.0.1:9876 (stream.viewer_address)
  python pipelines/stream.py data=semantickitti data.root=/data/kitti stream.segment=08
"""

import hydra
from omegaconf import DictConfig

from dynocc.config.compose import check_command_line
from dynocc.runtime import replay
from dynocc.stages import hydra_entry


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> None:
    hydra_entry(replay.run, cfg)


if __name__ == "__main__":
    check_command_line()
    main()
