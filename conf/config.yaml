# dynocc: the root of the configuration. `dvc exp run -S key=value` composes this folder into
# params.yaml; stage scripts run by hand compose it directly (python pipelines/<stage>.py).
# No ${hydra:...} interpolations here: DVC drops the hydra node when it composes.
defaults:
  - data: sim
  - _self_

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
