"""Sensor poses of a sequence of scans by LiDAR odometry, with KISS-ICP (the optional
``kiss-icp`` package: ``pip install 'dynocc[odometry]'``).

KISS-ICP (Vizzo et al., RA-L 2023) registers each scan, voxel-downsampled, to a local voxel
map of the previous ones with point-to-point ICP under a constant-velocity initial guess and
an adaptive correspondence threshold. Poses are world-from-sensor ``(4, 4)`` float64 with the
world the first scan's sensor frame (so the first pose is the identity), metres.

Ground returns may be left out of the registration (``ground="remove"``, the MRF ground
segmentation of :mod:`dynocc.grids.ground` in the vehicle frame): a sensor of fixed beam
angles sees flat ground at the same sensor-frame points in every scan, wherever it is, so
on flat and regular ground these returns pull the estimate towards standing still.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynocc.errors import SourceError

INSTALL_HINT = "pip install 'dynocc[odometry]' (kiss-icp)"
GROUND_CHOICES = ("remove", "keep")


def kiss_icp_available() -> bool:
    """Whether the ``kiss_icp`` package can be imported."""
    try:
        import kiss_icp.kiss_icp  # noqa: F401
    except ImportError:
        return False
    return True


class ScanOdometry:
    """KISS-ICP over the scans of one sequence, fed in time order.

    Args:
        max_range_m: returns farther from the sensor are ignored, metres.
        min_range_m: returns nearer to the sensor are ignored (the vehicle's own body), m.
        voxel_size_m: the map's voxel size, metres; None for ``max_range_m / 100``
            (KISS-ICP's rule).
        threads: registration threads; 1 gives the same poses on every run.
        ground: ``"remove"`` registers only the returns that are not ground, ``"keep"`` all.
        sensor_xyz_m: the sensor in the vehicle frame (ground segmentation works there), m.
    """

    def __init__(
        self,
        max_range_m: float,
        min_range_m: float,
        voxel_size_m: float | None,
        threads: int,
        ground: str = "remove",
        sensor_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ):
        if ground not in GROUND_CHOICES:
            raise ValueError(f"ground must be one of {GROUND_CHOICES}, got {ground!r}")
        self.remove_ground = ground == "remove"
        self.sensor_xyz_m = np.asarray(sensor_xyz_m, np.float64)
        try:
            from kiss_icp.config import KISSConfig
            from kiss_icp.kiss_icp import KissICP
        except ImportError:
            raise SourceError(
                f"estimating poses by LiDAR odometry needs kiss-icp: {INSTALL_HINT}, "
                "or give a poses file"
            ) from None
        config = KISSConfig(
            data={
                "max_range": float(max_range_m),
                "min_range": float(min_range_m),
                "deskew": False,
            },
            mapping={
                "voxel_size": float(voxel_size_m)
                if voxel_size_m is not None
                else float(max_range_m) / 100.0
            },
            registration={"max_num_threads": int(threads)},
        )
        self._odometry = KissICP(config=config)

    def register(self, points: np.ndarray, where: Path | str = "") -> np.ndarray:
        """The world-from-sensor pose ``(4, 4)`` of the next scan, from its ``(N, 3)``
        sensor-frame points (metres); SourceError naming ``where`` if registration fails."""
        points = np.asarray(points, np.float64)
        if self.remove_ground:
            from dynocc.grids.ground import remove_ground

            points = points[~remove_ground(points + self.sensor_xyz_m)]
        try:
            self._odometry.register_frame(points, np.zeros(0))
        except (RuntimeError, ValueError) as error:
            raise SourceError(f"{where}: LiDAR odometry failed on this scan ({error})") from None
        pose = np.array(self._odometry.last_pose, np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise SourceError(f"{where}: LiDAR odometry gave a non-finite pose for this scan")
        return pose
