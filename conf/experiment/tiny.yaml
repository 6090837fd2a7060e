# @package _global_
# A pipeline small enough to run end to end in a few minutes on 2 cores (3 segments of
# 7 frames, 16-beam sensor, one-epoch networks a few thousand parameters big). Every stage
# runs, the RGM-offset ablation's k5 variants too: a segment needs more frames than the
# largest RGM offset (5) to have a frame whose every RGM is valid. The tests run it; a person
# can run the same by hand:
#   dvc exp run -S experiment=tiny
#   python pipelines/<stage>.py experiment=tiny
# Its numbers say nothing about the method: it checks that every stage runs and connects.
data:
  sim:
    num_segments: 3
    frames_per_segment: 7
    world:
      warmup_s: 2.0
      blocks_x: 2
      blocks_y: 2
      num_moving_vehicles: 6
      num_parked_vehicles: 6
      num_pedestrians: 8
      num_cyclists: 2
    lidar:
      num_beams: 16
      azimuth_steps: 256
simulate:
  num_workers: 1
  figure_frame: 1
trainer:
  num_threads: 1
segmenter:
  width: 0.125
  max_epochs: 1
  batch_size: 2
  rgm_offsets: [1]
  max_frames_per_split: 4
segmenter_ablation:             # a budget of its own, as in the demo (the test of the
  max_epochs: 1                 # ablation's MLflow parent relies on it differing)
  max_frames_per_split: 3
predictor:
  window: 4
  observed: 2
  batch_size: 1
  require_dynamic: false
  train_crop_cells: 32
  max_windows: 2
  max_eval_windows: 2
  mode1: {max_epochs: 1}
  mode2: {max_epochs: 1}
  networks:
    double_prong: {static_stack: [2, 4], dynamic_stack: [2, 4]}
    prednet: {stack_sizes: [2, 4]}
    double_prong_flow: {channels: [4, 4, 4, 4], dilations: [2], refine_channels: 2}
  training:                     # the paper families in 32 bits (the tests' pinned values)
    double_prong: {precision: 32-true}
    prednet: {precision: 32-true}
    predrnnpp: {precision: 32-true}
    mim: {precision: 32-true}
    double_prong_flow: {train_crop_cells: 32, max_windows: 2, mode1: {max_epochs: 1}, mode2: {max_epochs: 1}}
