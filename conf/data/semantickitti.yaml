# SemanticKITTI layout: <root>/sequences/NN/{velodyne,labels,poses.txt,calib.txt,times.txt}
# (labels/ optional: without it there is no ground truth and predicted masks are used).
#   python pipelines/preprocess.py data=semantickitti data.root=/path/to/dataset
# Reader options (sequences, labels, sensor mounting) are under data.semantickitti in
# conf/config.yaml, e.g. data.semantickitti.sequences='["00","08"]'.
source: semantickitti
root: data/semantickitti
