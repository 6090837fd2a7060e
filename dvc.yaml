# The dynocc pipeline. Every stage runs its Hydra app on the composed params.yaml (so DVC
# tracks exactly the parameters that ran); `dvc exp run -S key=value` recomposes conf/ first.
vars:
  - hydra_args: --config-dir . --config-name params hydra.run.dir=. hydra.output_subdir=null hydra/job_logging=stdout hydra/hydra_logging=none

stages:
  # every parameter checked before any stage removes its outputs: the root stages depend on
  # its stamp, so a bad `dvc exp run -S key=value` fails here with nothing removed
  check_config:
    cmd: python pipelines/check_config.py ${hydra_args}
    deps:
      - pipelines/check_config.py
      - src/dynocc/stages/check_config.py
      - src/dynocc/config
    params:
      - params.yaml:
    outs:
      - metrics/config_check.json:
          cache: false

  simulate:
    cmd: python pipelines/simulate.py ${hydra_args}
    deps:
      - metrics/config_check.json
      - pipelines/simulate.py
      - src/dynocc/stages/__init__.py
      - src/dynocc/data/sim
      - src/dynocc/data/archive.py
      - src/dynocc/data/frame.py
      - src/dynocc/stages/simulate.py
      - src/dynocc/stages/pool.py
    params:
      - seed
      - data.sim
      - paths.sim
      - simulate
    outs:
      - data/sim:
          persist: true
      # stage timings: not declared metrics (they change with the machine's load)
      - metrics/timings/simulate.json:
          cache: false
    metrics:
      - metrics/simulate.json:
          cache: false
    plots:
      - plots/simulate/sweep.png:
          cache: false

  preprocess:
    cmd: python pipelines/preprocess.py ${hydra_args}
    deps:
      - metrics/config_check.json
      - pipelines/preprocess.py
      - src/dynocc/stages/__init__.py
      - src/dynocc/grids
      - src/dynocc/representations.py
      - src/dynocc/stages/preprocess.py
      - src/dynocc/stages/pool.py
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
      - metrics/timings/preprocess.json:
          cache: false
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
      - src/dynocc/stages/__init__.py
      - src/dynocc/models
      - src/dynocc/registry.py
      - src/dynocc/lit
      - src/dynocc/metrics
      - src/dynocc/store
      - src/dynocc/stages/train_segmenter.py
      - data/grids
    params:
      - seed
      - segmenter
      - trainer
      # the store check (the store's identity)
      - grid
      - preprocess
      - data.source
    outs:
      - models/segmenter
    metrics:
      - metrics/segmenter.json:
          cache: false

  generate_masks:
    cmd: python pipelines/generate_masks.py ${hydra_args}
    deps:
      - pipelines/generate_masks.py
      - src/dynocc/stages/__init__.py
      - src/dynocc/stages/generate_masks.py
      - src/dynocc/lit
      - src/dynocc/models
      - src/dynocc/registry.py
      - src/dynocc/metrics
      - src/dynocc/store
      - models/segmenter
      - data/grids
    params:
      - segmenter.rgm_offsets
      - segmenter.store_dir
      - masks
      - grid
      - preprocess
      - data.source
    outs:
      - data/masks
    metrics:
      - metrics/masks.json:
          cache: false

  # The RGM time-offset ablation: one segmenter per variant under the equal budget of
  # segmenter_ablation (passed explicitly below), then one table and bar plot. A variant
  # is one line here and one metrics file in the table's deps (e.g. k2: {offsets: "[2]"}).
  train_segmenter_ablation:
    foreach:
      none: {offsets: "[]"}
      k1: {offsets: "[1]"}
      k5: {offsets: "[5]"}
      k1-2-5: {offsets: "[1,2,5]"}
    do:
      cmd: >-
        python pipelines/train_segmenter.py ${hydra_args}
        'segmenter.rgm_offsets=${item.offsets}' segmenter.variant=${key}
        segmenter.ablation_group=rgm_offsets
        segmenter.max_epochs=${segmenter_ablation.max_epochs}
        segmenter.max_frames_per_split=${segmenter_ablation.max_frames_per_split}
        segmenter.width=${segmenter_ablation.width}
        segmenter.lr=${segmenter_ablation.lr}
        segmenter.select_on=${segmenter_ablation.select_on}
        segmenter.checkpoint_dir=models/segmenter_ablation/${key}
        segmenter.metrics_path=metrics/segmenter_ablation/${key}.json
      deps:
        - pipelines/train_segmenter.py
        - src/dynocc/stages/__init__.py
        - src/dynocc/models
        - src/dynocc/registry.py
        - src/dynocc/lit
        - src/dynocc/metrics
        - src/dynocc/store
        - src/dynocc/stages/train_segmenter.py
        - data/grids
      params:
        - seed
        - segmenter
        - segmenter_ablation
        - trainer
        - grid
        - preprocess
        - data.source
      outs:
        - models/segmenter_ablation/${key}
      metrics:
        - metrics/segmenter_ablation/${key}.json:
            cache: false

  segmenter_ablation:
    cmd: python pipelines/segmenter_ablation.py ${hydra_args}
    deps:
      - pipelines/segmenter_ablation.py
      - src/dynocc/stages/__init__.py
      - src/dynocc/stages/segmenter_ablation.py
      - metrics/segmenter_ablation/none.json
      - metrics/segmenter_ablation/k1.json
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
          title: RGM time-offset ablation, test dynamic IoU per variant
          template: bar_horizontal_sorted
      - plots/segmenter_ablation.png:
          cache: false

  # Occupancy prediction: one stage per entry of `predictors` in params.yaml (the double
  # prong under each mask source and the baselines), each trained in mode 1 then mode 2
  # under the same budget (predictor.*). A foreach over the table rather than a DVC matrix:
  # a full matrix would also train the baselines under mask sources they do not read.
  train_predictor:
    foreach: ${predictors}
    do:
      cmd: >-
        python pipelines/train_predictor.py ${hydra_args}
        predictor.family=${item.family} predictor.mask_source=${item.mask_source}
        predictor.ego_motion=${item.ego_motion} predictor.name=${key}
      deps:
        - pipelines/train_predictor.py
        - src/dynocc/stages/__init__.py
        - src/dynocc/models
        - src/dynocc/registry.py
        - src/dynocc/lit
        - src/dynocc/metrics
        - src/dynocc/store
        - src/dynocc/stages/train_predictor.py
        - src/dynocc/ego_motion.py
        - src/dynocc/baselines.py
        - src/dynocc/object_baselines.py
        - src/dynocc/object_tracks.py
        - src/dynocc/motion_prior.py
        - src/dynocc/grids
        - data/grids
        - data/masks
      # Only what this entry reads (tests/test_dvc_yaml.py keeps the list complete): the
      # predictor keys less the four the command sets and the other families' networks and
      # training overrides, so changing one family's network or overrides re-runs that
      # family's entries and evaluate.
      # predictor.outside_fill, loss_cells and footprint are read by compensated entries
      # only; an implicit entry re-runs when they change, with identical results (one knob
      # for every entry).
      params:
        - seed
        - grid
        - trainer
        - preprocess
        - data.source
        - predictor.networks.${item.family}
        - predictor.training.${item.family}
        - predictor.store_dir
        - predictor.masks_dir
        - predictor.output
        - predictor.future_poses
        - predictor.outside_fill
        - predictor.loss_cells
        - predictor.footprint
        - predictor.checkpoint_root
        - predictor.metrics_dir
        - predictor.window
        - predictor.observed
        - predictor.batch_size
        - predictor.require_dynamic
        - predictor.train_stride
        - predictor.max_windows
        - predictor.max_eval_windows
        - predictor.train_crop_cells
        - predictor.gradient_clip_val
        - predictor.dynamic_weight
        - predictor.full_weight
        - predictor.prediction_error
        - predictor.occupied_weight
        - predictor.ss_start
        - predictor.ss_steps
        - predictor.num_workers
        - predictor.resume
        - predictor.mode1
        - predictor.mode2
      outs:
        - models/predictor/${key}
        - metrics/predictor/timings/${key}.json:
            cache: false
      metrics:
        - metrics/predictor/${key}.json:
            cache: false

  evaluate:
    cmd: python pipelines/evaluate.py ${hydra_args}
    deps:
      - pipelines/evaluate.py
      - src/dynocc/stages/__init__.py
      - src/dynocc/stages/evaluate.py
      - src/dynocc/ego_motion.py
      - src/dynocc/baselines.py
      - src/dynocc/object_baselines.py
      - src/dynocc/object_tracks.py
      - src/dynocc/motion_prior.py
      - src/dynocc/grids
      - src/dynocc/metrics
      - src/dynocc/report
      - src/dynocc/viz
      - src/dynocc/lit
      - src/dynocc/models
      - src/dynocc/registry.py
      - src/dynocc/store
      - data/grids
      - data/masks
      # every train_predictor output (one folder per entry of `predictors`)
      - models/predictor
      - metrics/segmenter.json
      - metrics/masks.json
      - metrics/segmenter_ablation.json
    params:
      - seed
      - grid
      - predictor.window
      - predictor.observed
      - predictor.metrics_dir
      # the training windows the *_border_vacated baselines estimate their constant from
      - predictor.store_dir
      - predictor.require_dynamic
      - predictor.train_stride
      - predictor.max_windows
      - predictors
      - evaluate
      - trainer
      - preprocess
      - data.source
    outs:
      # the report and its figures (not the whole folder: reports/cpu_long.md is a committed
      # record of another run, which DVC would delete before every evaluate)
      - reports/results.md:
          cache: false
      - reports/figures:
          cache: false
      # the per-horizon rows (the top-level plots below draw them) and per-metric tables
      - plots/eval_by_horizon.json:
          cache: false
      - plots/eval_by_horizon:
          cache: false
    metrics:
      - metrics/eval.json:
          cache: false
      - metrics/headline.json:
          cache: false
    plots:
      - plots/eval_by_horizon.png:
          cache: false
      - plots/eval_by_horizon_motion.png:
          cache: false

# Per-horizon curves of every model (`dvc plots show`), one per prediction metric that has
# one: one line per model, from the long table the evaluate stage writes (the `by_model`
# template colours the lines by its `model` column, so the list of models lives only in
# params.yaml).
# Generated from the metric registry by `make params` (python -m dynocc.metrics.dvc_plots).
plots:
  - eval_mse_by_horizon:
      template: by_model
      title: MSE of the occupancy probability by horizon, one line per model
      x_label: seconds ahead
      y_label: MSE
      x: seconds
      y:
        plots/eval_by_horizon.json: mse
  - eval_dynamic_mse_by_horizon:
      template: by_model
      title: MSE on dynamic cells by horizon, one line per model
      x_label: seconds ahead
      y_label: dynamic MSE
      x: seconds
      y:
        plots/eval_by_horizon.json: dynamic_mse
  - eval_image_similarity_by_horizon:
      template: by_model
      title: Image Similarity by horizon, one line per model
      x_label: seconds ahead
      y_label: Image Similarity (cells)
      x: seconds
      y:
        plots/eval_by_horizon.json: image_similarity
  - eval_moving_soft_iou_by_horizon:
      template: by_model
      title: soft-IoU of the moving cells by horizon, one line per model
      x_label: seconds ahead
      y_label: moving soft-IoU
      x: seconds
      y:
        plots/eval_by_horizon.json: moving_soft_iou
  - eval_moving_mse_by_horizon:
      template: by_model
      title: MSE on moving cells and ghosts by horizon, one line per model
      x_label: seconds ahead
      y_label: moving MSE
      x: seconds
      y:
        plots/eval_by_horizon.json: moving_mse
  - eval_occupancy_auc_by_horizon:
      template: by_model
      title: PR-AUC of the observed occupancy by horizon, one line per model
      x_label: seconds ahead
      y_label: occupancy PR-AUC
      x: seconds
      y:
        plots/eval_by_horizon.json: occupancy_auc
  - eval_occupancy_soft_iou_by_horizon:
      template: by_model
      title: soft-IoU of the observed occupancy by horizon, one line per model
      x_label: seconds ahead
      y_label: occupancy soft-IoU
      x: seconds
      y:
        plots/eval_by_horizon.json: occupancy_soft_iou
  - eval_flow_epe_by_horizon:
      template: by_model
      title: flow end-point error by horizon, one line per model
      x_label: seconds ahead
      y_label: flow EPE (m)
      x: seconds
      y:
        plots/eval_by_horizon.json: flow_epe
