paths:
  output_root: .
  data: data
  sim: data/sim
  grids: data/grids
  masks: data/masks
  models: models
  metrics: metrics
  plots: plots
  reports: reports
data:
  source: sim
  root: data/sim
  sim:
    num_segments: 10
    frames_per_segment: 60
    moving_speed_vehicle_mps: 1.3888888888888888
    moving_speed_other_mps: 0.8333333333333334
    world:
      blocks_x: 3
      blocks_y: 3
      block_size_m: 75.0
      lanes_per_direction: 1
      avenue_lanes_per_direction: 2
      avenue_median_width_m: 1.5
      avenue_lane_width_m: 3.2
      lane_width_m: 3.5
      parking_width_m: 2.3
      sidewalk_width_m: 3.0
      curb_height_min_m: 0.08
      curb_height_max_m: 0.25
      sidewalk_cross_slope_min: 0.01
      sidewalk_cross_slope_max: 0.03
      driveway_spacing_m: 30.0
      road_fall_m: 0.12
      max_sidewalk_rise_m: 0.3
      curve_radius_m: 25.0
      num_dead_ends: 1
      dead_end_length_m: 45.0
      signal_probability: 0.65
      speed_limit_mps: 13.9
      heightfield_resolution_m: 0.15
      terrain_slope: 0.02
      terrain_bump_amplitude_m: 0.3
      terrain_bump_wavelength_m: 45.0
      num_moving_vehicles: 118
      num_parked_vehicles: 1000
      num_pedestrians: 400
      num_cyclists: 40
      standing_pedestrian_fraction: 0.15
      pull_out_rate_per_s: 0.05
      ego_max_speed_mps: 12.0
      warmup_s: 20.0
    lidar:
      num_beams: 64
      inclination_min_deg: -17.6
      inclination_max_deg: 2.4
      beam_spacing: waymo
      azimuth_steps: 1024
      max_range_m: 75.0
      min_range_m: 0.5
      range_noise_std_m: 0.02
      dropout_prob: 0.03
      mount_xyz_m:
      - 1.43
      - 0.0
      - 2.18
      rate_hz: 10.0
trainer:
  accelerator: cpu
  devices: 1
  num_nodes: 1
  strategy: auto
  precision: 32-true
  deterministic: true
  num_threads: 2
  log_every_n_steps: 10
  num_sanity_val_steps: 0
seed: 0
grid:
  size_cells: 128
  resolution_m: 0.3333333333333333
  max_point_height_m: 3.0
  ego_footprint_x_m:
  - -0.8
  - 4.371
  ego_footprint_y_m:
  - -1.0
  - 1.0
simulate:
  num_workers: 2
  figure_segment: 0
  figure_frame: 10
preprocess:
  out_dir: data/grids
  num_workers: 2
  ground_method: mrf
  free_space: all_returns
  rgm_offsets:
  - 1
  - 2
  - 5
  rgm_tolerance_cells: 1
  alpha: 0.9
  occupied_mass: 0.95
  free_mass: 0.95
  dynamic_source: auto
  dynamic_vehicle_mps: 1.3888888888888888
  dynamic_other_mps: 0.8333333333333334
  box_enlarge_m: 0.4
  split_ratios:
    train: 0.6
    val: 0.1
    test: 0.3
  figure_frame: 30
segmenter:
  store_dir: data/grids
  rgm_offsets:
  - 5
  width: 0.125
  dropout: 0.2
  batch_size: 8
  max_epochs: 8
  lr: 0.005
  momentum: 0.9
  weight_decay: 0.0001
  warmup_epochs: 1.0
  decay_per_epoch: 0.99
  augment: true
  max_frames_per_split: 200
  threshold_dilation: 0
  class_weight_power: 0.0
  calibrate_threshold: false
  select_on: iou_dynamic
  checkpoint_dir: models/segmenter
  metrics_path: metrics/segmenter.json
  variant: main
  ablation_group: ''
  resume: false
  precision: null
segmenter_ablation:
  max_epochs: 5
  max_frames_per_split: 100
  width: 0.125
  lr: 0.005
  select_on: iou_mean
masks:
  out_dir: data/masks
  checkpoint: models/segmenter/best.ckpt
  batch_size: 16
predictors:
  double_prong_predicted_ego:
    family: double_prong
    mask_source: predicted
    ego_motion: compensated
  prednet_ego:
    family: prednet
    mask_source: none
    ego_motion: compensated
  predrnnpp_ego:
    family: predrnnpp
    mask_source: none
    ego_motion: compensated
  mim_ego:
    family: mim
    mask_source: none
    ego_motion: compensated
  double_prong_flow_ego:
    family: double_prong_flow
    mask_source: predicted
    ego_motion: compensated
  double_prong_flow_gt_ego:
    family: double_prong_flow
    mask_source: gt
    ego_motion: compensated
  double_prong_flow_none_ego:
    family: double_prong_flow
    mask_source: none
    ego_motion: compensated
predictor:
  store_dir: data/grids
  masks_dir: data/masks
  family: double_prong
  mask_source: predicted
  ego_motion: implicit
  output: residual
  future_poses: constant_velocity
  outside_fill: border
  loss_cells: covered
  footprint: learned
  name: double_prong_predicted
  checkpoint_root: models/predictor
  metrics_dir: metrics/predictor
  window: 20
  observed: 5
  batch_size: 4
  require_dynamic: true
  train_stride: 1
  max_windows: 100
  max_eval_windows: 4
  train_crop_cells: 32
  gradient_clip_val: 1.0
  dynamic_weight: 10.0
  full_weight: 10.0
  prediction_error: abs
  occupied_weight: 1.0
  ss_start: 1.0
  ss_steps: null
  num_workers: 0
  resume: false
  mode1:
    max_epochs: 2
    lr: 0.003
    full_weight: null
  mode2:
    max_epochs: 1
    lr: 0.0003
    full_weight: null
  networks:
    double_prong:
      static_stack:
      - 2
      - 16
      - 32
      dynamic_stack:
      - 2
      - 16
    prednet:
      stack_sizes:
      - 2
      - 16
      - 32
    predrnnpp:
      num_hidden:
      - 16
      - 16
      filter_size: 5
      patch_size: 4
    mim:
      num_hidden:
      - 16
      - 16
      - 16
      filter_size: 5
      patch_size: 4
    double_prong_flow:
      channels:
      - 16
      - 24
      - 32
      - 32
      dilations:
      - 2
      - 4
      refine_channels: 8
      rigid_objects: true
      mask_growth_cells: 2
      velocity_prior: registered
  training:
    double_prong:
      precision: bf16-mixed
    prednet:
      precision: bf16-mixed
    predrnnpp:
      precision: bf16-mixed
    mim:
      precision: bf16-mixed
    double_prong_flow:
      train_crop_cells: null
      max_windows: null
      full_weight: 0.0
      dynamic_weight: 20.0
      precision: bf16-mixed
      mode1:
        max_epochs: 4
        lr: 0.002
      mode2:
        max_epochs: 2
        lr: 0.0005
        full_weight: 1.0
evaluate:
  models:
  - double_prong_predicted_ego
  - prednet_ego
  - predrnnpp_ego
  - mim_ego
  - double_prong_flow_ego
  - double_prong_flow_gt_ego
  - double_prong_flow_none_ego
  baselines:
  - last_frame
  - constant_velocity_last_frame
  - ego_compensated_last_frame
  - constant_velocity_last_frame_border
  - ego_compensated_last_frame_border
  - constant_velocity_last_frame_border_vacated
  - ego_compensated_last_frame_border_vacated
  - constant_velocity_objects
  - constant_velocity_objects_registered
  - constant_velocity_objects_labelled
  metrics:
    image_similarity:
      missing_rule: reference
  checkpoint_root: models/predictor
  store_dir: data/grids
  masks_dir: data/masks
  batch_size: 4
  max_test_windows: null
  latency_repeats: 3
  report_path: reports/results.md
  headline:
    mse:
      dpf_ego: double_prong_flow_ego
      dp_ego: double_prong_predicted_ego
      cv_border: constant_velocity_last_frame_border
      cv_vacated: constant_velocity_last_frame_border_vacated
      cv_last: constant_velocity_last_frame
      last: last_frame
    is:
      dpf_ego: double_prong_flow_ego
      dp_ego: double_prong_predicted_ego
      cv_border: constant_velocity_last_frame_border
      cv_vacated: constant_velocity_last_frame_border_vacated
      cv_last: constant_velocity_last_frame
    msiou_1s:
      dpf_ego: double_prong_flow_ego
      cv_objects: constant_velocity_objects
      cv_objects_labelled: constant_velocity_objects_labelled
      cv_last: constant_velocity_last_frame
stream:
  models_dir: models
  predictor: double_prong_predicted_ego
  segment: '0'
  max_frames: null
  realtime: false
  precision: bf16
  backend: openvino
  observed_frames: null
  summary_every: 10
  viewer: false
  viewer_address: 127.0.0.1
  recording: null
  gif: null
  summary_path: null
tracking:
  enabled: true
  experiment: dynocc
  uri: null
