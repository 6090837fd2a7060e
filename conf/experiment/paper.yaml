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
preprocess:
  rgm_tolerance_cells: 0
  free_space: border_rays     # the predecessors' grid, which the paper's numbers come from
segmenter:
  width: 1.0
  lr: 0.01                    # LiDAR-MOS's SalsaNext learning rate
  class_weight_power: 1.0     # LiDAR-MOS's inverse-frequency CE weights
  batch_size: 16
  max_epochs: 60
  max_frames_per_split: null
  rgm_offsets: [5]
segmenter_ablation:
  max_epochs: 60
  max_frames_per_split: null
  width: 1.0
  lr: 0.01                    # the segmenter's, as LiDAR-MOS
  select_on: iou_dynamic      # LiDAR-MOS keeps the best moving-class IoU
predictor:
  batch_size: 16
  max_windows: null
  max_eval_windows: null
  train_crop_cells: null
  output: direct              # the paper's implicit models predict the grid itself
  mode1: {max_epochs: 30, lr: 0.0001}
  mode2: {max_epochs: 10, lr: 0.00001}
  networks:
    double_prong: {static_stack: [2, 48, 96], dynamic_stack: [2, 48]}   # 1.88 M (paper 1.8 M)
    prednet: {stack_sizes: [2, 42, 84]}                                  # 1.23 M (paper 1.2 M)
    predrnnpp: {num_hidden: [28, 28, 28, 28], filter_size: 5, patch_size: 4}   # 1.83 M
    mim: {num_hidden: [54, 54, 54, 54], filter_size: 5, patch_size: 4}         # 6.89 M
    double_prong_flow: {channels: [32, 64, 128, 128], dilations: [2, 4, 8], refine_channels: 16}   # 0.74 M
  training:
    double_prong_flow: {mode1: {max_epochs: 30, lr: 0.001}, mode2: {max_epochs: 10, lr: 0.0002}}
# Every family in both settings: the default table (conf/predictors/default.yaml) plus the
# rows it leaves out (the paper family's mask-source ablation, the implicit rows).
predictors:
  double_prong_predicted: {family: double_prong, mask_source: predicted, ego_motion: implicit}
  double_prong_gt_ego: {family: double_prong, mask_source: gt, ego_motion: compensated}
  double_prong_none_ego: {family: double_prong, mask_source: none, ego_motion: compensated}
  prednet: {family: prednet, mask_source: none, ego_motion: implicit}
  double_prong_gt: {family: double_prong, mask_source: gt, ego_motion: implicit}
  double_prong_none: {family: double_prong, mask_source: none, ego_motion: implicit}
  predrnnpp: {family: predrnnpp, mask_source: none, ego_motion: implicit}
  mim: {family: mim, mask_source: none, ego_motion: implicit}
# the implicit double prong's MSE beside the compensated rows in metrics/headline.json
evaluate:
  headline:
    mse: {dp: double_prong_predicted}
