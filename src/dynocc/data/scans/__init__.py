"""Folders of LiDAR scans (KITTI ``.bin``, ``.pcd``, ``.ply``) as frame records: the reader of
``data.source=scan_folder`` (:mod:`dynocc.data.sources.scan_folder`).

* :mod:`~dynocc.data.scans.formats`: the point cloud file readers;
* :mod:`~dynocc.data.scans.folder`: folders, scan times, poses, the frame factory;
* :mod:`~dynocc.data.scans.odometry`: poses by LiDAR odometry (KISS-ICP, optional).
"""

from dynocc.data.scans.folder import ScanFrames, open_segments, scan_times
from dynocc.data.scans.formats import SCAN_SUFFIXES, read_bin, read_pcd, read_ply, read_scan
from dynocc.data.scans.odometry import ScanOdometry, kiss_icp_available

__all__ = [
    "SCAN_SUFFIXES",
    "ScanFrames",
    "ScanOdometry",
    "kiss_icp_available",
    "open_segments",
    "read_bin",
    "read_pcd",
    "read_ply",
    "read_scan",
    "scan_times",
]
