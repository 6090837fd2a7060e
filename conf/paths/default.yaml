# Where the stages read and write, relative to the working directory (the checkout). Every
# other path of the configuration interpolates these, so one override moves them together.
data: data                    # datasets and derived data (DVC outputs)
grids: ${paths.data}/grids    # the preprocess store
masks: ${paths.data}/masks    # the generate_masks output
models: models                # checkpoints
metrics: metrics              # metrics files (tracked in git, read by dvc metrics)
reports: reports              # the evaluation report and its figures
