# dynocc: the root of the configuration. `dvc exp run -S key=value` composes this folder into
# params.yaml; stage scripts run by hand compose it directly (python pipelines/<stage>.py).
# No ${hydra:...} interpolations here: DVC drops the hydra node when it composes.
#
# Each top-level key X of the composition has one home, conf/X/<choice>.yaml, picked below
# (X=<choice> on the command line picks another, e.g. data=waymo_v2 or trainer=ddp);
# X.key=value overrides one value. conf/experiment/ holds whole configurations that
# override several sections at once. The schema (src/dynocc/config/) types and checks
# every key and holds no values.
defaults:
  - paths: default                # where the stages read and write
  - data: sim                     # the data source and its reader's options: sim | waymo_v2 | semantickitti
  - trainer: default              # Lightning Trainer: default (one CPU process) | ddp
  - _self_
  - grid: default                 # the bird's-eye grid
  - simulate: default             # stage simulate
  - preprocess: default           # stage preprocess: ground, representations, splits
  - segmenter: default            # stage train_segmenter
  - segmenter_ablation: default   # the budget of the RGM-offset ablation's variants
  - masks: default                # stage generate_masks
  - predictors: default           # the table of predictors the pipeline trains and evaluates
  - predictor: default            # stage train_predictor (one entry of the table)
  - evaluate: default             # stage evaluate
  - stream: default               # online replay (pipelines/stream.py)
  - tracking: default             # MLflow
  - experiment: null              # none | paper | tiny | cpu_long

seed: 0                           # seeds every random draw of every stage

# Hand-run and multirun outputs of Hydra itself go to the git-ignored outputs/ folder.
hydra:
  run:
    dir: outputs/runs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
