# dynocc: the root of the configuration. `dvc exp run -S key=value` composes this folder into
# params.yaml; stage scripts run by hand compose it directly (python pipelines/<stage>.py).
# No ${hydra:...} interpolations here: DVC drops the hydra node when it composes.
defaults:
  - data: sim
  - trainer: default
  - _self_
  - experiment: null

seed: 0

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
  out_dir: data/grids
  num_workers: 2
  ground_method: mrf          # mrf | rings (the predecessors' rule, for comparison)
  rgm_offsets: [1, 2, 5]      # residual offsets stored, in frames
  alpha: 0.9                  # information aging of the evidential filter
  occupied_mass: 0.95
  free_mass: 0.95
  dynamic_source: auto        # auto: per-point moving labels where a source has them, else boxes
  dynamic_vehicle_mps: 1.3888888888888888   # 5 km/h
  dynamic_other_mps: 0.8333333333333334     # 3 km/h
  box_enlarge_m: 0.4
  split_ratios: {train: 0.6, val: 0.1, test: 0.3}
  figure_frame: 30

# Static / dynamic segmentation: SalsaNext on [SGM one-hot, RGM channels].
segmenter:
  store_dir: data/grids
  rgm_offsets: [5]            # the paper's choice (0.5 s), picked on validation
  width: 0.25                 # channel multiplier; 1.0 is the paper's 6.7 M network
  dropout: 0.2
  batch_size: 8
  max_epochs: 12              # the paper: 60 (conf/experiment/paper.yaml)
  lr: 0.01
  momentum: 0.9
  weight_decay: 0.0001
  warmup_epochs: 1.0
  decay_per_epoch: 0.99
  augment: true
  max_frames_per_split: 200   # seeded subset per split per run, to fit the CPU demo
  threshold_dilation: 0       # of the RGM in the non-learned baseline, cells
  checkpoint_dir: models/segmenter
  metrics_path: metrics/segmenter.json
  variant: main
  ablation_group: ""
  resume: false               # continue from <checkpoint_dir>/last.ckpt if it exists

# The RGM time-offset ablation (dvc.yaml foreach stage `train_segmenter_ablation`):
# each variant trains under this smaller, equal budget.
segmenter_ablation:
  max_epochs: 3
  max_frames_per_split: 100

masks:
  out_dir: data/masks
  checkpoint: models/segmenter/best.ckpt
  batch_size: 16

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
