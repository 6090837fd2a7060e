# Where the stages read and write, relative to the working directory (the checkout). Every
# other path of the configuration (store, masks, checkpoint and metrics folders, the
# report, each stage's metrics and plots files) derives from these.
#
# output_root: where a run writes every output (".": the checkout, as dvc.yaml runs it).
# A hand run that must not touch the pipeline's outputs sets it to another folder:
#   python pipelines/preprocess.py paths.output_root=/tmp/try preprocess.alpha=0.5
# writes data/grids, metrics/preprocess.json and plots/preprocess/ under /tmp/try and still
# reads its inputs (data/sim) from the checkout. (A Hydra multirun writes each job's outputs
# under its job folder instead.)
output_root: .
data: data                    # datasets and derived data (DVC outputs)
sim: ${paths.data}/sim        # where simulate writes its archives (never another source's data.root)
grids: ${paths.data}/grids    # the preprocess store
masks: ${paths.data}/masks    # the generate_masks output
models: models                # checkpoints
metrics: metrics              # metrics files (tracked in git, read by dvc metrics)
plots: plots                  # figures and plot data (read by dvc plots)
reports: reports              # the evaluation report and its figures
