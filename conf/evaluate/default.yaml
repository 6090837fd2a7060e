# The `evaluate` stage: every trained predictor and the trivial baselines on the test split.
models: ${oc.dict.keys:predictors}   # every entry of `predictors`
# *_border: the last grid's border extends outward; *_border_vacated: also the cells the
# ego leaves at their training-window mean (the constant a compensated model starts from)
# constant_velocity_objects: the predicted masks' objects also moved at their velocity;
# constant_velocity_objects_registered: the same objects at their registered velocity;
# constant_velocity_objects_labelled: the labelled boxes moved instead (skipped for a store
# without motion labels)
baselines: [last_frame, constant_velocity_last_frame, ego_compensated_last_frame, constant_velocity_last_frame_border, ego_compensated_last_frame_border, constant_velocity_last_frame_border_vacated, ego_compensated_last_frame_border_vacated, constant_velocity_objects, constant_velocity_objects_registered, constant_velocity_objects_labelled]
# Options of the prediction metrics (dynocc.metrics.prediction, one file each; every
# registered metric is computed): {metric: {option: value}}; a metric not named keeps its defaults
metrics:
  image_similarity:
    missing_rule: reference       # reference (the paper's code: H + W per missing class-direction) | once
checkpoint_root: ${predictor.checkpoint_root}   # <checkpoint_root>/<model>/mode2.ckpt
store_dir: ${paths.grids}         # the grid store it reads
masks_dir: ${paths.masks}         # the mask store it reads
batch_size: 4                     # windows per forward pass
max_test_windows: null            # null: every non-overlapping test window
latency_repeats: 3                # 15-step predictions of one window timed per model
report_path: ${paths.reports}/results.md         # the generated report
# metrics/headline.json, the columns `dvc exp show` keeps (docs/usage.md, DVC):
# {metric: {column: table row}}; metrics: a metric's short name (mse | dyn_mse | is | msiou |
# msiou_1s | mmse | occ_auc | occ_siou | epe) or latency_ms; a null value is left out
headline:
  mse: {dpf_ego: double_prong_flow_ego, dp_ego: double_prong_predicted_ego, cv_border: constant_velocity_last_frame_border, cv_vacated: constant_velocity_last_frame_border_vacated, cv_last: constant_velocity_last_frame, last: last_frame}
  is: {dpf_ego: double_prong_flow_ego, dp_ego: double_prong_predicted_ego, cv_border: constant_velocity_last_frame_border, cv_vacated: constant_velocity_last_frame_border_vacated, cv_last: constant_velocity_last_frame}
  msiou_1s: {dpf_ego: double_prong_flow_ego, cv_objects: constant_velocity_objects, cv_objects_labelled: constant_velocity_objects_labelled, cv_last: constant_velocity_last_frame}
