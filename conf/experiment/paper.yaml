# @package _global_
# The paper's configuration (for a GPU): full Waymo sensor geometry, full-width SalsaNext,
# 60 epochs. Use with `dvc exp run -S experiment=paper -S data=waymo_v2 ...` or
# `python pipelines/train_segmenter.py experiment=paper`.
data:
  sim:
    num_segments: 100
    frames_per_segment: 199
    lidar:
      azimuth_steps: 2650
segmenter:
  width: 1.0
  batch_size: 16
  max_epochs: 60
  max_frames_per_split: null
  rgm_offsets: [5]
segmenter_ablation:
  max_epochs: 60
  max_frames_per_split: null
