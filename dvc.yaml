# The dynocc pipeline. Every stage runs its Hydra app on the composed params.yaml (so DVC
# tracks exactly the parameters that ran); `dvc exp run -S key=value` recomposes conf/ first.
vars:
  - hydra_args: --config-dir . --config-name params hydra.run.dir=. hydra.output_subdir=null hydra/job_logging=stdout hydra/hydra_logging=none

stages:
  simulate:
    cmd: python pipelines/simulate.py ${hydra_args}
    deps:
      - pipelines/simulate.py
      - src/dynocc/data/sim
      - src/dynocc/data/archive.py
      - src/dynocc/data/frame.py
      - src/dynocc/stages/simulate.py
    params:
      - seed
      - data.sim
      - data.root
      - simulate
    outs:
      - data/sim:
          persist: true
    metrics:
      - metrics/simulate.json:
          cache: false
    plots:
      - plots/simulate/sweep.png:
          cache: false

  preprocess:
    cmd: python pipelines/preprocess.py ${hydra_args}
    deps:
      - pipelines/preprocess.py
      - src/dynocc/grids
      - src/dynocc/representations.py
      - src/dynocc/stages/preprocess.py
      - src/dynocc/store
      - data/sim
    params:
      - seed
      - grid
      - preprocess
      - data.source
      - data.root
    outs:
      - data/grids:
          persist: true
    metrics:
      - metrics/preprocess.json:
          cache: false
    plots:
      - plots/preprocess:
          cache: false
