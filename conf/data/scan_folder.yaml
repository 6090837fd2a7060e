# A folder of LiDAR scans: KITTI .bin (float32 x, y, z, intensity), .pcd (ascii or binary)
# or .ply (ascii or binary), in the sensor frame (x forward, y left, z up, metres).
# data.root is one folder of scans (one segment) or holds one sub-folder of scans per segment.
#   python pipelines/preprocess.py data=scan_folder data.root=/path/to/scans
# Scan times: <folder>/<times_file> (seconds, one a line) if present, else rate_hz if set,
# else the file names (seconds with a decimal point, or integer nanoseconds of 18+ digits).
# Poses: <folder>/<poses_file> (KITTI poses.txt layout: 12 numbers a line, the 3x4
# world-from-sensor pose) if present, else estimated by LiDAR odometry (kiss-icp:
# pip install 'dynocc[odometry]'). Guide: docs/own-data.md.
# The simulator's settings stay in the composition (the simulate stage reads data.sim),
# so that every stage of dvc.yaml resolves.
defaults:
  - sim
  - _self_

source: scan_folder
root: data/scans
scan_folder:
  segments: []              # sub-folders to read; empty: every one (or data.root itself)
  times_file: times.txt     # one time a line, seconds; used where the folder has it
  rate_hz: null             # scans at k / rate_hz seconds, where there is no times file
  poses_file: poses.txt     # world-from-sensor 3x4 poses; where missing: odometry
  odometry: kiss_icp        # kiss_icp | none (none: a poses file is required)
  sensor_xyz_m: [0.81, 0.0, 1.73]   # the sensor in the vehicle frame (ground below the rear axle): set yours
  drop_non_finite: false    # true: drop NaN / inf points (organized clouds); false: an error
  kiss_icp:
    max_range_m: 100.0      # returns farther are ignored by the odometry
    min_range_m: 0.0        # returns nearer are ignored (e.g. the vehicle's own body)
    voxel_size_m: null      # null: max_range_m / 100
    threads: 1              # 1: the same poses on every run; 0: all cores
    ground: remove          # remove: register the non-ground returns (flat ground holds fixed-beam scans still) | keep
