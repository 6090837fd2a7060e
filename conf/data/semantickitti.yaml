# SemanticKITTI layout: <root>/sequences/NN/{velodyne,labels,poses.txt,calib.txt,times.txt}
# (labels/ optional: without it there is no ground truth and predicted masks are used).
#   python pipelines/preprocess.py data=semantickitti data.root=/path/to/dataset
# The reader's options are below, e.g. data.semantickitti.sequences='["00","08"]'.
# The simulator's settings stay in the composition (the simulate stage reads data.sim),
# so that every stage of dvc.yaml resolves; `dvc exp run evaluate -S data=semantickitti ...` runs
# only the stages upstream of evaluate, without simulate.
defaults:
  - sim
  - _self_

source: semantickitti
root: data/semantickitti
semantickitti:
  sequences: []             # e.g. ["00", "08"]; empty: every folder under data.root/sequences
  use_labels: true          # read labels/ where a sequence has it
  sensor_xyz_m: [0.81, 0.0, 1.73]   # Velodyne in the vehicle frame (ground below the rear axle), approx.
