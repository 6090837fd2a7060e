"""``data.source=scan_folder``: a folder of LiDAR scans (KITTI ``.bin``, ``.pcd``, ``.ply``)
with times from a file or the file names and poses from a file or LiDAR odometry
(:mod:`dynocc.data.scans`); options ``data.scan_folder``, whose defaults are in
``conf/data/scan_folder.yaml``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from omegaconf import MISSING

from dynocc.data.frame import Segment
from dynocc.data.scans.odometry import GROUND_CHOICES
from dynocc.data.sources._base import DataSource, require
from dynocc.registry import register

ODOMETRY_CHOICES = ("kiss_icp", "none")


@dataclass
class KissIcpOptions:
    """``data.scan_folder.kiss_icp``: the LiDAR odometry's settings."""

    max_range_m: float = MISSING
    min_range_m: float = MISSING
    voxel_size_m: float | None = MISSING
    threads: int = MISSING
    ground: str = MISSING

    def validate(self) -> None:
        key = "data.scan_folder.kiss_icp"
        require(self.max_range_m > 0, f"{key}.max_range_m", self.max_range_m, "> 0")
        require(
            0 <= self.min_range_m < self.max_range_m,
            f"{key}.min_range_m",
            self.min_range_m,
            "in [0, max_range_m)",
        )
        require(
            self.voxel_size_m is None or self.voxel_size_m > 0,
            f"{key}.voxel_size_m",
            self.voxel_size_m,
            "> 0 or null",
        )
        require(self.threads >= 0, f"{key}.threads", self.threads, ">= 0 (0: all cores)")
        require(
            self.ground in GROUND_CHOICES,
            f"{key}.ground",
            self.ground,
            f"one of {list(GROUND_CHOICES)}",
        )


@dataclass
class ScanFolderOptions:
    """``data.scan_folder``: which folders, where times and poses come from, the mounting."""

    segments: list[str] = MISSING
    times_file: str = MISSING
    rate_hz: float | None = MISSING
    poses_file: str = MISSING
    odometry: str = MISSING
    sensor_xyz_m: list[float] = MISSING
    drop_non_finite: bool = MISSING
    kiss_icp: KissIcpOptions = MISSING

    def validate(self) -> None:
        key = "data.scan_folder"
        require(
            self.rate_hz is None or self.rate_hz > 0, f"{key}.rate_hz", self.rate_hz, "> 0 or null"
        )
        require(
            self.odometry in ODOMETRY_CHOICES,
            f"{key}.odometry",
            self.odometry,
            f"one of {list(ODOMETRY_CHOICES)}",
        )
        xyz = list(self.sensor_xyz_m)
        require(len(xyz) == 3, f"{key}.sensor_xyz_m", xyz, "three numbers [x, y, z]")
        require(bool(self.times_file), f"{key}.times_file", self.times_file, "a file name")
        require(bool(self.poses_file), f"{key}.poses_file", self.poses_file, "a file name")
        self.kiss_icp.validate()


@register("source", "scan_folder")
class ScanFolderSource(DataSource):
    """The scan folders under ``data.root`` (the folder itself or its sub-folders)."""

    options = ScanFolderOptions

    def open_segments(self, root: Path, options: ScanFolderOptions) -> list[Segment]:
        from dynocc.data.scans import folder

        return folder.open_segments(root, options)
