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
  networks:
    double_prong_flow: {channels: [16, 32, 48, 48], dilations: [2, 4], refine_channels: 8}
  training:
    double_prong_flow: {mode1: {max_epochs: 14, lr: 0.002}, mode2: {max_epochs: 2, lr: 0.0005}}
# the default table plus the paper family's mask-source ablation and the implicit rows
predictors:
  double_prong_predicted: {family: double_prong, mask_source: predicted, ego_motion: implicit}
  double_prong_gt_ego: {family: double_prong, mask_source: gt, ego_motion: compensated}
  double_prong_none_ego: {family: double_prong, mask_source: none, ego_motion: compensated}
  prednet: {family: prednet, mask_source: none, ego_motion: implicit}
# the implicit double prong's MSE beside the compensated rows in metrics/headline.json
evaluate:
  headline:
    mse: {dp: double_prong_predicted}
