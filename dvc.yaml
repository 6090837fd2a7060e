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
      - src/dynocc/data
      # the configured dataset folder: data/sim (the simulate stage's output) by default,
      # a Waymo v2 or SemanticKITTI folder with -S data=waymo_v2 -S data.root=/path
      - ${data.root}
    params:
      - seed
      - grid
      - preprocess
      - data
    outs:
      - data/grids:
          persist: true
    metrics:
      - metrics/preprocess.json:
          cache: false
    plots:
      - plots/preprocess:
          cache: false

  train_segmenter:
    cmd: python pipelines/train_segmenter.py ${hydra_args}
    deps:
      - pipelines/train_segmenter.py
      - src/dynocc/models
      - src/dynocc/lit
      - src/dynocc/stages/train_segmenter.py
      - data/grids
    params:
      - seed
      - segmenter
      - trainer
    outs:
      - models/segmenter
    metrics:
      - metrics/segmenter.json:
          cache: false

  generate_masks:
    cmd: python pipelines/generate_masks.py ${hydra_args}
    deps:
      - pipelines/generate_masks.py
      - src/dynocc/stages/generate_masks.py
      - models/segmenter
      - data/grids
    params:
      - segmenter.rgm_offsets
      - segmenter.store_dir
      - masks
    outs:
      - data/masks
    metrics:
      - metrics/masks.json:
          cache: false

  # The RGM time-offset ablation: one segmenter per variant under an equal budget
  # (segmenter_ablation.*), then one table and bar plot.
  train_segmenter_ablation:
    foreach:
      none: {offsets: "[]"}
      k1: {offsets: "[1]"}
      k2: {offsets: "[2]"}
      k5: {offsets: "[5]"}
      k1-2-5: {offsets: "[1,2,5]"}
    do:
      cmd: >-
        python pipelines/train_segmenter.py ${hydra_args}
        'segmenter.rgm_offsets=${item.offsets}' segmenter.variant=${key}
        segmenter.ablation_group=rgm_offsets
        segmenter.checkpoint_dir=models/segmenter_ablation/${key}
        segmenter.metrics_path=metrics/segmenter_ablation/${key}.json
      deps:
        - pipelines/train_segmenter.py
        - src/dynocc/models
        - src/dynocc/lit
        - src/dynocc/stages/train_segmenter.py
        - data/grids
      params:
        - seed
        - segmenter
        - segmenter_ablation
        - trainer
      outs:
        - models/segmenter_ablation/${key}
      metrics:
        - metrics/segmenter_ablation/${key}.json:
            cache: false

  segmenter_ablation:
    cmd: python pipelines/segmenter_ablation.py ${hydra_args}
    deps:
      - pipelines/segmenter_ablation.py
      - src/dynocc/stages/segmenter_ablation.py
      - metrics/segmenter_ablation/none.json
      - metrics/segmenter_ablation/k1.json
      - metrics/segmenter_ablation/k2.json
      - metrics/segmenter_ablation/k5.json
      - metrics/segmenter_ablation/k1-2-5.json
    metrics:
      - metrics/segmenter_ablation.json:
          cache: false
    plots:
      - plots/segmenter_ablation.json:
          cache: false
          x: variant
          y: iou_dynamic
          template: bar_horizontal_sorted
      - plots/segmenter_ablation.png:
          cache: false

  # Occupancy prediction: the double prong under each mask source and the baselines, each
  # trained in mode 1 then mode 2 under the same budget (predictor.*). A foreach over
  # (model, mask source) pairs: a full DVC matrix would also train the baselines under mask
  # sources they do not read.
  train_predictor:
    foreach:
      double_prong_predicted: {model: double_prong, mask: predicted}
      double_prong_gt: {model: double_prong, mask: gt}
      double_prong_none: {model: double_prong, mask: none}
      prednet: {model: prednet, mask: none}
      predrnnpp: {model: predrnnpp, mask: none}
      mim: {model: mim, mask: none}
    do:
      cmd: >-
        python pipelines/train_predictor.py ${hydra_args}
        predictor.model=${item.model} predictor.mask_source=${item.mask} predictor.name=${key}
      deps:
        - pipelines/train_predictor.py
        - src/dynocc/models
        - src/dynocc/lit
        - src/dynocc/stages/train_predictor.py
        - data/grids
        - data/masks
      params:
        - seed
        - predictor
        - trainer
      outs:
        - models/predictor/${key}
      metrics:
        - metrics/predictor/${key}.json:
            cache: false

  evaluate:
    cmd: python pipelines/evaluate.py ${hydra_args}
    deps:
      - pipelines/evaluate.py
      - src/dynocc/stages/evaluate.py
      - src/dynocc/metrics
      - src/dynocc/viz
      - src/dynocc/lit
      - src/dynocc/models
      - data/grids
      - data/masks
      - models/predictor/double_prong_predicted
      - models/predictor/double_prong_gt
      - models/predictor/double_prong_none
      - models/predictor/prednet
      - models/predictor/predrnnpp
      - models/predictor/mim
      - metrics/segmenter.json
      - metrics/masks.json
      - metrics/segmenter_ablation.json
    params:
      - seed
      - grid
      - predictor.window
      - predictor.observed
      - predictor.metrics_dir
      - evaluate
      - trainer
    outs:
      - reports:
          cache: false
    metrics:
      - metrics/eval.json:
          cache: false
    plots:
      - plots/eval_by_horizon.json:
          cache: false
      - plots/eval_by_horizon:
          cache: false
      - plots/eval_by_horizon.png:
          cache: false

# Per-horizon curves of every model (`dvc plots show`): one line per model.
plots:
  - eval_mse_by_horizon:
      template: linear
      x: seconds
      y:
        plots/eval_by_horizon/mse.json: [double_prong_predicted, double_prong_gt, double_prong_none, prednet, predrnnpp, mim, last_frame, ego_compensated_last_frame]
  - eval_dynamic_mse_by_horizon:
      template: linear
      x: seconds
      y:
        plots/eval_by_horizon/dynamic_mse.json: [double_prong_predicted, double_prong_gt, double_prong_none, prednet, predrnnpp, mim, last_frame, ego_compensated_last_frame]
  - eval_image_similarity_by_horizon:
      template: linear
      x: seconds
      y:
        plots/eval_by_horizon/image_similarity.json: [double_prong_predicted, double_prong_gt, double_prong_none, prednet, predrnnpp, mim, last_frame, ego_compensated_last_frame]
