"""Range image -> vehicle-frame points (pure numpy, vectorised over pixels).

Row inclinations, column azimuths corrected by the extrinsic yaw, spherical -> Cartesian in
the sensor frame, the extrinsic to the vehicle frame and TOP's per-pixel rolling-shutter
correction; the steps are listed in ``docs/formats.md``, "Range image -> points".
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def beam_inclinations(
    num_rows: int, minimum: float, maximum: float, values: Sequence[float] | np.ndarray | None
) -> np.ndarray:
    """``(num_rows,)`` float64 inclination of every range-image row, radians, row 0 highest.

    ``values``: the calibration's explicit inclinations (ascending, one per beam) or None,
    in which case row ``i`` of the ascending list is ``min + (i + 0.5) / H * (max - min)``.
    """
    if values is not None:
        ascending = np.asarray(values, np.float64)
        if ascending.shape != (num_rows,):
            raise ValueError(
                f"has {ascending.size} inclinations for a range image of {num_rows} rows"
            )
    else:
        ascending = minimum + (np.arange(num_rows) + 0.5) / num_rows * (maximum - minimum)
    if not np.all(np.isfinite(ascending)):
        raise ValueError("has non-finite inclinations")
    return ascending[::-1].copy()


def column_azimuths(num_columns: int, extrinsic: np.ndarray) -> np.ndarray:
    """``(num_columns,)`` float64 sensor-frame azimuth of every column, radians.

    ``az_c = (2 (W - c - 0.5) / W - 1) pi - yaw0`` with ``yaw0 = atan2(E[1, 0], E[0, 0])``
    the extrinsic's yaw, so that after ``E`` column ``c`` points at vehicle azimuth
    ``pi - 2 pi (c + 0.5) / W`` (decreasing left to right).
    """
    yaw0 = np.arctan2(extrinsic[1, 0], extrinsic[0, 0])
    c = np.arange(num_columns, dtype=np.float64)
    return (2.0 * (num_columns - c - 0.5) / num_columns - 1.0) * np.pi - yaw0


def rotation_rpy(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (angles in radians)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
            np.stack([-sp, cp * sr, cp * cr], axis=-1),
        ],
        axis=-2,
    )


def _apply_rpy(
    points: np.ndarray, roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray
) -> np.ndarray:
    """``(N, 3)`` rows ``Rz(yaw) Ry(pitch) Rx(roll) @ p`` of ``points`` ``(N, 3)``, without
    forming the ``(N, 3, 3)`` matrices (same algebra as :func:`rotation_rpy`)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    # Rx(roll), then Ry(pitch), then Rz(yaw).
    y1 = cr * y - sr * z
    z1 = sr * y + cr * z
    x2 = cp * x + sp * z1
    z2 = -sp * x + cp * z1
    return np.stack((cy * x2 - sy * y1, sy * x2 + cy * y1, z2), axis=1)


def range_image_to_points(
    range_image: np.ndarray,
    inclinations: np.ndarray,
    extrinsic: np.ndarray,
    pixel_pose: np.ndarray | None = None,
    frame_pose: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns of one range image as vehicle-frame points.

    Args:
        range_image: ``(H, W, C >= 2)`` range image; channel 0 range (m), 1 intensity.
        inclinations: ``(H,)`` row inclinations, radians, row 0 highest
            (:func:`beam_inclinations`).
        extrinsic: ``(4, 4)`` vehicle-from-sensor transform.
        pixel_pose: optional ``(H, W, 6)`` per-pixel ``[roll, pitch, yaw, x, y, z]``
            world-from-vehicle poses (TOP's rolling-shutter correction); needs
            ``frame_pose``, the ``(4, 4)`` world-from-vehicle pose of the frame.

    Returns:
        ``(N, 3)`` float64 points in the vehicle frame (of ``frame_pose`` when corrected),
        metres; ``(N,)`` float32 intensity; ``(N,)`` int64 flat pixel index ``row * W + col``;
        in row-major pixel order, for the pixels with range > 0.
    """
    height, width = range_image.shape[:2]
    extrinsic = np.asarray(extrinsic, np.float64)
    channels = range_image.reshape(height * width, -1)
    flat = np.flatnonzero(channels[:, 0] > 0)
    rows, cols = np.divmod(flat, width)
    r = channels[flat, 0].astype(np.float64)
    incl = np.asarray(inclinations, np.float64)
    az = column_azimuths(width, extrinsic)
    r_cos_incl = r * np.cos(incl)[rows]  # trig per row and per column, then gathered
    sensor = np.stack(
        (r_cos_incl * np.cos(az)[cols], r_cos_incl * np.sin(az)[cols], r * np.sin(incl)[rows]),
        axis=1,
    )
    # einsum, not `@`: a BLAS (N, 3) x (3, 3) product is ten times slower here.
    points = np.einsum("ij,nj->ni", extrinsic[:3, :3], sensor) + extrinsic[:3, 3]
    if pixel_pose is not None:
        if frame_pose is None:
            raise ValueError("pixel_pose needs frame_pose")
        pix = pixel_pose.reshape(height * width, -1)[flat].astype(np.float64)
        world = _apply_rpy(points, pix[:, 0], pix[:, 1], pix[:, 2]) + pix[:, 3:6]
        frame_pose = np.asarray(frame_pose, np.float64)
        points = np.einsum("ji,nj->ni", frame_pose[:3, :3], world - frame_pose[:3, 3])
    intensity = channels[flat, 1].astype(np.float32)
    return points, intensity, flat.astype(np.int64)
