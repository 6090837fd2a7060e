# @package _global_
# A longer CPU run of the demo data (2 cores; hours, not minutes): every frame, more epochs.
# `dvc exp run -S experiment=cpu_long`, or one stage by hand, e.g.
# `python pipelines/train_segmenter.py experiment=cpu_long`.
segmenter:
  max_epochs: 36
  max_frames_per_split: null
segmenter_ablation:
  max_epochs: 12
  max_frames_per_split: 200
predictor:
  max_windows: null
  max_eval_windows: null
  mode1: {max_epochs: 6, lr: 0.003}
  mode2: {max_epochs: 3, lr: 0.0003}
