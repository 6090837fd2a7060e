# Waymo Open Dataset v2 (perception, parquet): <root>/<component>/<segment>.parquet for the
# components lidar, lidar_calibration, lidar_pose, lidar_box and vehicle_pose.
#   dvc exp run -S data=waymo_v2 -S data.root=/path/to/waymo_v2/training
# The reader's options are below, e.g. -S 'data.waymo_v2.lidars=[TOP,FRONT]'.
# The simulator's settings stay in the composition (the simulate stage reads data.sim),
# so that every stage of dvc.yaml resolves; `dvc exp run evaluate -S data=waymo_v2 ...` runs
# only the stages upstream of evaluate, without simulate.
defaults:
  - sim
  - _self_

source: waymo_v2
root: data/waymo_v2
waymo_v2:
  lidars: [TOP]             # TOP (the paper), FRONT, SIDE_LEFT, SIDE_RIGHT, REAR
  returns: 1                # 1: first return only, 2: both returns
  segments: []              # context names to read; empty: every segment under data.root
