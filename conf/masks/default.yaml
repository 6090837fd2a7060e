# The `generate_masks` stage: predicted dynamic masks of every frame of every split.
out_dir: ${paths.masks}           # the mask store
checkpoint: ${paths.models}/segmenter/best.ckpt   # the segmenter that predicts them (train_segmenter's)
batch_size: 16                    # grids per forward pass
