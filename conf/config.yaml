# dynocc: the root of the configuration. `dvc exp run -S key=value` composes this folder into
# params.yaml; stage scripts run by hand compose it directly (python pipelines/<stage>.py).
# No ${hydra:...} interpolations here: DVC drops the hydra node when it composes.
defaults:
  - paths: default
  - data: sim
  - trainer: default
  - _self_
  - experiment: null

seed: 0

# Options of the real-data readers (used when data=waymo_v2 or data=semantickitti picks the
# source; kept here so that every data choice composes the same keys).
data:
  waymo_v2:
    lidars: [TOP]             # TOP (the paper), FRONT, SIDE_LEFT, SIDE_RIGHT, REAR
    returns: 1                # 1: first return only, 2: both returns
    segments: []              # context names to read; empty: every segment under data.root
  semantickitti:
    sequences: []             # e.g. ["00", "08"]; empty: every folder under data.root/sequences
    use_labels: true          # read labels/ where a sequence has it
    sensor_xyz_m: [0.81, 0.0, 1.73]   # Velodyne in the vehicle frame (ground below the rear axle), approx.

# Bird's-eye grid around the ego vehicle, vehicle frame, metres.
grid:
  size_cells: 128
  resolution_m: 0.3333333333333333
  max_point_height_m: 3.0
  ego_footprint_x_m: [-0.8, 4.371]
  ego_footprint_y_m: [-1.0, 1.0]

simulate:
  num_workers: 2
  figure_segment: 0
  figure_frame: 10

# Occupancy representations (SGM, RGM, eOGM, dynamic masks) and the splits.
preprocess:
  out_dir: ${paths.grids}
  num_workers: 2
  ground_method: mrf          # mrf | rings (the predecessors' rule, for comparison)
  free_space: all_returns     # all_returns | nonground_returns | border_rays (the predecessors')
  rgm_offsets: [1, 2, 5]      # residual offsets stored, in frames
  rgm_tolerance_cells: 1      # a class 'changes' only if absent within this many cells (0: the paper)
  alpha: 0.9                  # information aging of the evidential filter
  occupied_mass: 0.95
  free_mass: 0.95
  dynamic_source: auto        # auto: per-point moving labels where a source has them, else boxes
  dynamic_vehicle_mps: 1.3888888888888888   # 5 km/h (the simulator's moving flags use the same)
  dynamic_other_mps: 0.8333333333333334     # 3 km/h
  box_enlarge_m: 0.4
  split_ratios: {train: 0.6, val: 0.1, test: 0.3}
  figure_frame: 30

# Static / dynamic segmentation: SalsaNext on [SGM one-hot, RGM channels].
segmenter:
  store_dir: ${paths.grids}
  rgm_offsets: [5]            # the paper's choice (0.5 s), picked on validation
  width: 0.125                # channel multiplier; 1.0 is the paper's 6.7 M network (0.25 trained unstably at lr 0.01 on the issue-12 SGMs)
  dropout: 0.2
  batch_size: 8
  max_epochs: 10              # the paper: 60 (conf/experiment/paper.yaml)
  lr: 0.005                   # SGD; LiDAR-MOS (and experiment=paper) use 0.01, which trained unstably at the demo width (test dynamic IoU 0.47 / 0.72 for seeds 0 / 1, 0.68 / 0.82 at 0.005)
  momentum: 0.9
  weight_decay: 0.0001
  warmup_epochs: 1.0
  decay_per_epoch: 0.99
  augment: true
  max_frames_per_split: 200   # seeded subset per split per run, to fit the CPU demo
  threshold_dilation: 0       # of the RGM in the non-learned baseline, cells
  class_weight_power: 0.0      # CE weights (1 / (freq + 0.001)) ** power; 1: LiDAR-MOS (paper config)
  calibrate_threshold: false  # pick the dynamic-probability threshold on validation (else 0.5)
  select_on: iou_dynamic       # validation metric of best.ckpt: iou_dynamic | iou_mean (of static and dynamic)
  checkpoint_dir: ${paths.models}/segmenter
  metrics_path: ${paths.metrics}/segmenter.json
  variant: main
  ablation_group: ""
  resume: false               # continue from <checkpoint_dir>/last.ckpt if it exists

# The RGM time-offset ablation (dvc.yaml foreach stage `train_segmenter_ablation`):
# each variant trains under this smaller, equal budget (dvc.yaml passes it as
# segmenter.max_epochs, .max_frames_per_split, .width, .lr and .select_on).
segmenter_ablation:
  max_epochs: 8               # at 6 no single offset had left the all-static plateau
  max_frames_per_split: 100
  width: 0.125                # (at 3 epochs of width 0.25 the variants ranked nothing)
  lr: 0.005                   # the main segmenter's (0.01: only [1, 2, 5] trained in 6 epochs)
  select_on: iou_mean         # iou_dynamic picked the degenerate all-dynamic first epoch of the variants that learned nothing

masks:
  out_dir: ${paths.masks}
  checkpoint: ${paths.models}/segmenter/best.ckpt   # the main train_segmenter output
  batch_size: 16

# Every predictor the pipeline trains and evaluates: name -> family (dynocc.lit.forecasters),
# mask source (gt | predicted | none; a family that reads no mask says none) and ego motion
# (implicit: the paper's, each frame in its own vehicle frame | compensated: predicted in the
# last observed frame, then warped to each future frame; evaluate reports a compensated
# model with constant-velocity future poses as <name> and with recorded ones as
# <name>_planned). The dvc.yaml foreach stage `train_predictor` runs one entry each;
# `evaluate` runs them all.
predictors:
  double_prong_predicted: {model: double_prong, mask_source: predicted, ego_motion: implicit}
  prednet: {model: prednet, mask_source: none, ego_motion: implicit}
  double_prong_predicted_ego: {model: double_prong, mask_source: predicted, ego_motion: compensated}
  double_prong_gt_ego: {model: double_prong, mask_source: gt, ego_motion: compensated}
  double_prong_none_ego: {model: double_prong, mask_source: none, ego_motion: compensated}
  prednet_ego: {model: prednet, mask_source: none, ego_motion: compensated}
  predrnnpp_ego: {model: predrnnpp, mask_source: none, ego_motion: compensated}
  mim_ego: {model: mim, mask_source: none, ego_motion: compensated}

# Occupancy prediction (train_predictor): one model, trained in mode 1 (t+1, teacher forcing)
# then mode 2 (recursive, from mode 1). model / mask_source / name pick one entry by hand.
predictor:
  store_dir: ${paths.grids}
  masks_dir: ${paths.masks}
  model: double_prong         # a family: double_prong | prednet | predrnnpp | mim | a plug-in
  mask_source: predicted      # gt | predicted | none (families that read masks)
  ego_motion: implicit        # implicit (the paper's) | compensated (dynocc.lit.ego_frame)
  output: residual            # an implicit model's output: residual (last real frame + a zero-initialised residual: untrained = last frame) | direct (the paper's); compensated is always residual
  future_poses: constant_velocity   # a compensated model's future poses when it predicts: constant_velocity | recorded
  outside_fill: border        # a compensated model's future cells beyond its fixed frame's grid: border (its border cells extended) | vacuous (unknown)
  loss_cells: covered         # a compensated model's losses in its fixed frame: covered (cells each target frame's grid covers, less its ego footprint) | all (every cell)
  footprint: learned          # a compensated model's cells the ego leaves: learned (start from their mean masses over the training windows; the network refines) | vacuous (forced unknown, as the baselines)
  name: double_prong_predicted   # outputs: <checkpoint_root>/<name>/, <metrics_dir>/<name>.json
  checkpoint_root: ${paths.models}/predictor
  metrics_dir: ${paths.metrics}/predictor
  window: 20                  # frames per window (2 s at 10 Hz)
  observed: 5                 # observed frames; the other 15 are predicted
  batch_size: 4
  require_dynamic: true       # train only on windows with a dynamic cell (the predecessors)
  train_stride: 1             # training windows overlap; evaluation windows never do
  max_windows: 100            # seeded subset of training windows (CPU demo); null: all
  max_eval_windows: 4         # seeded subset of validation windows; null: all
  train_crop_cells: 32        # random square crops for training (CPU demo); null: whole grid
  gradient_clip_val: 1.0
  dynamic_weight: 10.0        # mode 1: static + 10 x dynamic layer-0 error
  full_weight: 10.0           # mode 2: 10 x full + 1 x dynamic
  prediction_error: abs       # double prong and PredNet, losses on predicted masses: abs (the paper's MAE) | square (what MSE scores; the RNN baselines' loss)
  occupied_weight: 1.0        # weight of occupied target cells in the losses on predicted masses (1: the paper)
  ss_start: 1.0               # RNN baselines, mode 2: scheduled sampling from this
  ss_steps: null              # ... down to 0 over this many steps; null: the whole mode-2 run
  num_workers: 0
  resume: false               # continue each mode from <checkpoint_root>/<name>/resume_mode<m>.ckpt (written every epoch) if it exists
  mode1: {max_epochs: 2, lr: 0.003}   # the paper: lr 1e-4 (conf/experiment/paper.yaml)
  mode2: {max_epochs: 1, lr: 0.0003}  # the paper: lr 1e-5
  networks:                   # CPU demo sizes; the paper's are in conf/experiment/paper.yaml
    double_prong: {static_stack: [2, 16, 32], dynamic_stack: [2, 16]}
    prednet: {stack_sizes: [2, 16, 32]}
    predrnnpp: {num_hidden: [16, 16], filter_size: 5, patch_size: 4}
    mim: {num_hidden: [16, 16, 16], filter_size: 5, patch_size: 4}

# The evaluation of every trained predictor and of the trivial baselines on the test split.
evaluate:
  models: ${oc.dict.keys:predictors}   # every entry of `predictors`
  # *_border: the last grid's border extends outward; *_border_vacated: also the cells the
  # ego leaves at their training-window mean (the constant a compensated model starts from)
  baselines: [last_frame, constant_velocity_last_frame, ego_compensated_last_frame, constant_velocity_last_frame_border, ego_compensated_last_frame_border, constant_velocity_last_frame_border_vacated, ego_compensated_last_frame_border_vacated]
  image_similarity_rule: reference    # reference (the paper's code: H + W per missing class-direction) | once
  checkpoint_root: ${predictor.checkpoint_root}   # <checkpoint_root>/<model>/mode2.ckpt
  store_dir: ${paths.grids}
  masks_dir: ${paths.masks}
  batch_size: 4
  max_test_windows: null      # null: every non-overlapping test window
  latency_repeats: 3          # 15-step predictions of one window timed per model
  report_path: ${paths.reports}/results.md
  # metrics/headline.json, the columns `dvc exp show` keeps (README, Evaluation):
  # {metric: {column: table row}}; metrics: mse | dyn_mse | is | latency_ms
  headline:
    mse: {dp_ego: double_prong_predicted_ego, cv_border: constant_velocity_last_frame_border, cv_vacated: constant_velocity_last_frame_border_vacated, cv_last: constant_velocity_last_frame, dp: double_prong_predicted, last: last_frame}
    is: {dp_ego: double_prong_predicted_ego, cv_border: constant_velocity_last_frame_border, cv_vacated: constant_velocity_last_frame_border_vacated, cv_last: constant_velocity_last_frame}

# Online use (python pipelines/stream.py; not a DVC stage): one segment of data.source replayed
# through dynocc.runtime.StreamingForecaster, built from the pipeline's models.
stream:
  models_dir: ${paths.models}
  predictor: double_prong_predicted_ego   # a folder of <models_dir>/predictor; null: grids and masks only
  segment: "0"                # index into the source's segments, or a segment name
  max_frames: null            # null: the whole segment
  realtime: false             # true: paced at the sensor's 10 Hz; false: as fast as possible
  precision: bf16             # 32 | bf16 (where the CPU has native bf16; else 32, with a warning)
  backend: openvino           # torch | onnxruntime | openvino: the networks exported once, parity-checked (dynocc[onnx]); openvino in bf16 was fastest here (README, Online use)
  observed_frames: null       # the predictor's observed window in sweeps; null: as trained (5, evaluate's forecasts). 2 to 4: fewer recurrent steps, but other forecasts (on the demo, up to 7.2e-3 for the double prongs, 7.2e-2 for prednet_ego; README, Online use)
  summary_every: 10           # sweeps between live latency lines (0: only the final one)
  viewer: false               # open the live rerun viewer (a display and dynocc[viewer])
  recording: null             # write a rerun recording (.rrd) here (dynocc[viewer])
  gif: null                   # write an animated GIF of the replay here
  summary_path: null          # write the latency summary (JSON) here

tracking:
  enabled: true
  experiment: dynocc
  uri: null   # null: sqlite:///<repo root>/mlflow.db

# Hand-run and multirun outputs of Hydra itself go to the git-ignored outputs/ folder.
hydra:
  run:
    dir: outputs/runs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
