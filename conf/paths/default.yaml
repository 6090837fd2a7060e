# Where the stages read and write, relative to the working directory (the checkout). The
# other paths of the configuration (store, masks, checkpoint and metrics folders, the report)
# interpolate these. The stages' fixed output files (metrics/<stage>.json, plots/) and the
# paths in dvc.yaml do not follow them yet.
data: data                    # datasets and derived data (DVC outputs)
grids: ${paths.data}/grids    # the preprocess store
masks: ${paths.data}/masks    # the generate_masks output
models: models                # checkpoints
metrics: metrics              # metrics files (tracked in git, read by dvc metrics)
reports: reports              # the evaluation report and its figures
