"""The names of the ego-motion settings of the predictors (torch-free, for the config).

* ``EGO_MOTION_MODES``: ``predictor.ego_motion``; ``implicit`` (the paper: every frame in its
  own vehicle frame) or ``compensated`` (the window in the vehicle frame of the last
  observed frame; :mod:`dynocc.lit.ego_frame`).
* ``FUTURE_POSE_SOURCES``: ``predictor.future_poses``, where a compensated model takes the
  future poses from: ``constant_velocity`` (extrapolated from the observed poses) or
  ``recorded`` (the dataset's, standing for a planner's intended motion).
* ``PREDICTOR_OUTPUTS``: ``predictor.output``; ``direct`` (the paper: the network's
  prediction is the output) or ``residual`` (a zero-initialised residual over the latest
  real frame, so that an untrained model is the static world; a compensated model is
  always residual).
* ``OUTSIDE_FILLS``: ``predictor.outside_fill``, what a compensated model's future frames
  hold where the last observed grid does not reach (the ego drives into unseen space):
  ``vacuous`` (zero mass, unknown) or ``border`` (the fixed frame's border cells extended
  outward, :func:`dynocc.grids.warp.warp_masses`); also the ``*_border`` baselines.
* ``LOSS_CELLS``: ``predictor.loss_cells``, where a compensated model's losses are taken
  in its fixed frame: ``covered`` (only the cells each target frame's grid covers) or
  ``all`` (every cell, also those a warped target leaves vacuous because that frame never
  looked there; the behaviour before this option).
* ``FOOTPRINT_MODES``: ``predictor.footprint``, what a compensated model predicts in the
  cells the ego occupies at the last observed frame, which it leaves as it drives on:
  ``vacuous`` (forced unknown before the output warp, as the eOGM filter forgets the
  previous footprint; models trained before this option) or ``learned`` (the residual
  base there starts from the cells' mean masses over the training windows, and the
  network refines it).
* ``PREDICTION_ERRORS``: ``predictor.prediction_error``, the error of the double prong's
  and PredNet's losses on predicted masses: ``abs`` (the paper's MAE) or ``square``
  (what the evaluation's MSE scores, as the RNN baselines train).
* ``PLANNED_SUFFIX``: ``evaluate`` reports a compensated model ``<name>`` twice, with
  constant-velocity poses as ``<name>`` and with recorded poses as ``<name>_planned``.
"""

EGO_MOTION_MODES = ("implicit", "compensated")
FUTURE_POSE_SOURCES = ("constant_velocity", "recorded")
PREDICTOR_OUTPUTS = ("direct", "residual")
OUTSIDE_FILLS = ("vacuous", "border")
LOSS_CELLS = ("covered", "all")
FOOTPRINT_MODES = ("learned", "vacuous")
PREDICTION_ERRORS = ("abs", "square")
PLANNED_SUFFIX = "_planned"

__all__ = [
    "EGO_MOTION_MODES",
    "FOOTPRINT_MODES",
    "FUTURE_POSE_SOURCES",
    "LOSS_CELLS",
    "OUTSIDE_FILLS",
    "PLANNED_SUFFIX",
    "PREDICTION_ERRORS",
    "PREDICTOR_OUTPUTS",
]
