# The RGM time-offset ablation (dvc.yaml foreach stage `train_segmenter_ablation`): the
# smaller, equal budget every variant trains under. dvc.yaml passes these to each variant as
# segmenter.max_epochs, .max_frames_per_split, .width, .lr and .select_on.
max_epochs: 5                     # epochs per variant (4 epochs on 50 frames learned no dynamic cell in any variant)
max_frames_per_split: 100         # seeded subset of frames per split; null: all
width: 0.125                      # channel multiplier of each variant's SalsaNext
lr: 0.005                         # SGD learning rate
select_on: iou_mean               # validation metric of each variant's best.ckpt: iou_dynamic | iou_mean
