# Every predictor the pipeline trains and evaluates: name -> family (dynocc.lit.families),
# mask source (gt | predicted | none; a family that reads no mask says none) and ego motion
# (implicit: the paper's, each frame in its own vehicle frame | compensated: predicted in the
# last observed frame, then warped to each future frame; evaluate reports a compensated
# model with constant-velocity future poses as <name> and with recorded ones as
# <name>_planned). The dvc.yaml foreach stage `train_predictor` runs one entry each;
# `evaluate` runs them all. The mask-source ablation runs on the family whose masks decide
# what moves (double_prong_flow); the paper family's (double_prong_gt_ego,
# double_prong_none_ego) and the implicit rows (the paper's own setting,
# double_prong_predicted, and prednet) are in experiment=cpu_long and experiment=paper, to
# keep the demo within its 20 minutes.
double_prong_predicted_ego: {family: double_prong, mask_source: predicted, ego_motion: compensated}
prednet_ego: {family: prednet, mask_source: none, ego_motion: compensated}
predrnnpp_ego: {family: predrnnpp, mask_source: none, ego_motion: compensated}
mim_ego: {family: mim, mask_source: none, ego_motion: compensated}
double_prong_flow_ego: {family: double_prong_flow, mask_source: predicted, ego_motion: compensated}
double_prong_flow_gt_ego: {family: double_prong_flow, mask_source: gt, ego_motion: compensated}
double_prong_flow_none_ego: {family: double_prong_flow, mask_source: none, ego_motion: compensated}
