# The `train_segmenter` stage: static / dynamic segmentation by SalsaNext on
# [SGM one-hot, RGM channels], its non-learned RGM-threshold baseline, and outputs.
store_dir: ${paths.grids}         # the grid store it reads
rgm_offsets: [5]                  # RGM offsets fed to the network, frames (5: 0.5 s at 10 Hz, the paper's)
width: 0.125                      # channel multiplier (1.0: the paper's 6.7 M-parameter network)
dropout: 0.2                      # dropout probability
batch_size: 8                     # grids per step
max_epochs: 8                     # the paper: 60 (conf/experiment/paper.yaml)
lr: 0.005                         # SGD learning rate (LiDAR-MOS and experiment=paper: 0.01)
momentum: 0.9                     # SGD momentum
weight_decay: 0.0001              # SGD L2 weight decay
warmup_epochs: 1.0                # linear learning-rate warm-up, epochs
decay_per_epoch: 0.99             # learning-rate factor per epoch after the warm-up
augment: true                     # random 90-degree rotations and mirrors of the training grids
max_frames_per_split: 200         # seeded subset of frames per split per run (CPU demo); null: all
threshold_dilation: 0             # dilation of the RGM in the non-learned baseline, cells
class_weight_power: 0.0           # CE weights (1 / (freq + 0.001)) ** power; 1: LiDAR-MOS (experiment=paper)
calibrate_threshold: false        # pick the dynamic-probability threshold on validation (else 0.5)
select_on: iou_dynamic            # validation metric of best.ckpt: iou_dynamic | iou_mean (of static and dynamic)
checkpoint_dir: ${paths.models}/segmenter        # best.ckpt, last.ckpt
metrics_path: ${paths.metrics}/segmenter.json    # test metrics
variant: main                     # the run's name (the ablation stage sets one per variant)
ablation_group: ""                # the ablation a variant belongs to (MLflow parent run); "": none
resume: false                     # continue from <checkpoint_dir>/last.ckpt if it exists
precision: null                   # Lightning precision of training; null: trainer.precision (masks are inferred in 32 bits)
