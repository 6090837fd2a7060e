# The `train_predictor` stage: one occupancy predictor, trained in mode 1 (t+1, teacher
# forcing) then mode 2 (recursive, from mode 1). dvc.yaml sets family, mask_source,
# ego_motion and name from each entry of `predictors`; a hand run picks them itself.
store_dir: ${paths.grids}         # the grid store it reads
masks_dir: ${paths.masks}         # the mask store it reads (mask_source: predicted)
family: double_prong              # double_prong | prednet | predrnnpp | mim | a plug-in (dynocc.lit.families)
mask_source: predicted            # gt | predicted | none (families that read masks)
ego_motion: implicit              # implicit (the paper's) | compensated (dynocc.lit.ego_frame)
output: residual                  # an implicit model's output: residual (last real frame + a zero-initialised residual: untrained = last frame) | direct (the paper's); compensated is always residual
future_poses: constant_velocity   # a compensated model's future poses when it predicts: constant_velocity | recorded
outside_fill: border              # a compensated model's future cells beyond its fixed frame's grid: border (its border cells extended) | vacuous (unknown)
loss_cells: covered               # a compensated model's losses in its fixed frame: covered (cells each target frame's grid covers, less its ego footprint) | all (every cell)
footprint: learned                # a compensated model's cells the ego leaves: learned (start from their mean masses over the training windows; the network refines) | vacuous (forced unknown, as the baselines)
name: double_prong_predicted      # outputs: <checkpoint_root>/<name>/, <metrics_dir>/<name>.json
checkpoint_root: ${paths.models}/predictor       # one folder per predictor
metrics_dir: ${paths.metrics}/predictor          # one metrics file per predictor
window: 20                        # frames per window (2 s at 10 Hz)
observed: 5                       # observed frames; the other window - observed are predicted
batch_size: 4                     # windows per step
require_dynamic: true             # train only on windows with a dynamic cell (the predecessors)
train_stride: 1                   # frames between training windows (they overlap); evaluation windows never do
max_windows: 100                  # seeded subset of training windows (CPU demo); null: all
max_eval_windows: 4               # seeded subset of validation windows; null: all
train_crop_cells: 32              # random square crops for training, cells (CPU demo); null: whole grid
gradient_clip_val: 1.0            # gradient norm clip; 0: none
dynamic_weight: 10.0              # mode 1: static + dynamic_weight x dynamic layer-0 error
full_weight: 10.0                 # mode 2: full_weight x full + 1 x dynamic error
prediction_error: abs             # double prong and PredNet, losses on predicted masses: abs (the paper's MAE) | square (what MSE scores; the RNN baselines' loss)
occupied_weight: 1.0              # weight of occupied target cells in the losses on predicted masses (1: the paper)
ss_start: 1.0                     # RNN baselines, mode 2: scheduled sampling from this probability
ss_steps: null                    # ... down to 0 over this many steps; null: the whole mode-2 run
num_workers: 0                    # data-loader worker processes (0: in the training process)
resume: false                     # continue each mode from <checkpoint_root>/<name>/resume_mode<m>.ckpt (written every epoch) if it exists
mode1: {max_epochs: 2, lr: 0.003, full_weight: null}   # Adam; the paper: lr 1e-4 (conf/experiment/paper.yaml); full_weight: this mode's, null: the one above
mode2: {max_epochs: 1, lr: 0.0003, full_weight: null}  # the paper: lr 1e-5
networks:                         # each family's network keyword arguments: CPU demo sizes (the paper's: conf/experiment/paper.yaml)
  double_prong: {static_stack: [2, 16, 32], dynamic_stack: [2, 16]}
  prednet: {stack_sizes: [2, 16, 32]}
  predrnnpp: {num_hidden: [16, 16], filter_size: 5, patch_size: 4}
  mim: {num_hidden: [16, 16, 16], filter_size: 5, patch_size: 4}
  double_prong_flow: {channels: [16, 24, 32, 32], dilations: [2, 4], refine_channels: 8, rigid_objects: true, mask_growth_cells: 2, velocity_prior: registered}   # 49.7 k; each tracked object moves with one velocity; the mask grown 2 cells through occupied cells; the prior: each track registered on its earlier masks (centroid: its centroid velocity)
training:                         # per family, the keys above it trains with instead (dynocc.config.sections_models.TRAINING_OVERRIDABLE; precision: trainer.precision); {}: the shared ones
  double_prong: {precision: bf16-mixed}   # the paper families: bf16 trains them ~20 % faster, same test MSE to 3 digits
  prednet: {precision: bf16-mixed}
  predrnnpp: {precision: bf16-mixed}
  mim: {precision: bf16-mixed}
  double_prong_flow:              # whole 128 x 128 grids (the motion must fit in the view), bf16; mode 1: the flow loss alone (full_weight 0; 4 epochs, ~250 steps), mode 2: the flow loss + the occupancy cross-entropy over 15 frames (2 epochs, ~125 steps)
    train_crop_cells: null
    max_windows: null
    full_weight: 0.0
    dynamic_weight: 20.0              # the occupancy term's moving cells weighted 1 + 20 (5 blurred them on the demo)
    precision: bf16-mixed
    mode1: {max_epochs: 4, lr: 0.002}
    mode2: {max_epochs: 2, lr: 0.0005, full_weight: 1.0}   # flow-only, this continuation lost test motion on the demo; with the occupancy term it gained
