"""Waymo Open Dataset v2 (perception, parquet) as frame records, with pyarrow only.

Layout (``docs/formats.md``, "Waymo Open Dataset v2"): ``<root>/<component>/<segment>.parquet``
for the five components read here, ``lidar``, ``lidar_calibration``, ``lidar_pose``,
``lidar_box`` and ``vehicle_pose``. A segment is one drive of about 20 s at 10 Hz
(about 199 frames); its name is the ``key.segment_context_name``.

Frames and units
----------------
* Range image ``(H, W, 4)``: channels range (m), intensity, elongation, no-label-zone flag;
  row 0 is the highest beam, columns run clockwise (azimuth decreasing left to right).
* Sensor frame of a laser: its extrinsic ``E`` (``(4, 4)``, vehicle from sensor) maps it to
  the vehicle frame (x forward, y left, z up, metres, origin on the ground below the mid
  rear axle: the frame of :class:`dynocc.data.frame.Frame`).
* World frame: Waymo's segment-fixed frame; ``vehicle_pose`` is world from vehicle.

Range image -> points (:func:`range_image_to_points`): inclination per row (explicit beam
inclinations or a uniform spread over ``[min, max]``, reversed so row 0 is the highest),
azimuth per column corrected by the extrinsic yaw, spherical -> Cartesian in the sensor
frame, ``E`` to the vehicle frame and, for TOP, the rolling-shutter correction: every
pixel's own vehicle pose (``lidar_pose``, ``[roll, pitch, yaw, x, y, z]``,
``R = Rz(yaw) Ry(pitch) Rx(roll)``) to the world, then the inverse of the frame's vehicle
pose back to the frame's vehicle frame. Pixels with range <= 0 are no returns.

Boxes (``lidar_box``) are in their frame's vehicle frame; their track ids are 63-bit
hashes of ``key.laser_object_id`` (stable across frames, segments and runs). Their
``velocity`` is derived from the displacement of the box centre between neighbouring
frames in the world frame (so ego motion is removed), expressed in the vehicle axes; the
``speed`` columns, whose frame is undocumented, serve only as a cross-check
(:func:`speed_cross_check`, logged per segment).

Memory: the small components (calibration, vehicle poses, boxes) are read whole; ``lidar``
and ``lidar_pose`` are streamed a few rows at a time with only the needed columns, so a
segment needs a few frames' range images at once whatever its length (files are in time
order; out-of-order rows are buffered until their frame is complete). Transforms stored as
float32 (the released ``vehicle_pose`` files) are cast to float64.

Every problem with the input raises :class:`dynocc.data.sources.SourceError` naming the
file and the field.

Modules (every name is re-exported here, so ``dynocc.data.waymo_v2.X`` keeps working):

* :mod:`~dynocc.data.waymo_v2.schema`: component, laser and column names;
* :mod:`~dynocc.data.waymo_v2.parquet`: checked parquet reads and row streaming;
* :mod:`~dynocc.data.waymo_v2.components`: calibration, vehicle poses, range-image cells;
* :mod:`~dynocc.data.waymo_v2.range_image`: range image -> vehicle-frame points;
* :mod:`~dynocc.data.waymo_v2.boxes`: boxes, track ids, displacement velocities;
* :mod:`~dynocc.data.waymo_v2.source`: :func:`open_segments` and the frame factory.
"""

# Re-exports (private helpers included) of the former single module.
# ruff: noqa: F401

from __future__ import annotations

import logging

from dynocc.data.waymo_v2.boxes import (
    SPEED_CHECK_TOLERANCE_MPS,
    _read_boxes,
    displacement_velocities,
    speed_cross_check,
    track_hash,
)
from dynocc.data.waymo_v2.components import (
    _range_image,
    _read_calibration,
    _read_vehicle_poses,
    read_vehicle_poses,
)
from dynocc.data.waymo_v2.parquet import (
    _ARROW_ERRORS,
    _STREAM_BATCH_ROWS,
    _aligned_rows,
    _check_segment_keys,
    _column_numpy,
    _fixed_lists,
    _open_parquet,
    _read_table,
    _stream_rows,
)
from dynocc.data.waymo_v2.range_image import (
    _apply_rpy,
    beam_inclinations,
    column_azimuths,
    range_image_to_points,
    rotation_rpy,
)
from dynocc.data.waymo_v2.schema import (
    _LASER_LABEL,
    BOX,
    BOX_CENTER,
    BOX_HEADING,
    BOX_SIZE,
    BOX_SPEED,
    BOX_TYPE,
    CALIB,
    CALIB_EXTRINSIC,
    CALIB_INCLINATION_MAX,
    CALIB_INCLINATION_MIN,
    CALIB_INCLINATION_VALUES,
    COMPONENTS,
    KEY_LASER,
    KEY_OBJECT,
    KEY_SEGMENT,
    KEY_TIMESTAMP,
    LASER_NAMES,
    LIDAR_COMPONENT,
    POSE_CHANNELS,
    POSE_COMPONENT,
    RANGE_CHANNELS,
    SOURCE,
    TOP,
    VEHICLE_POSE,
    _required_columns,
    _ri_column,
)
from dynocc.data.waymo_v2.source import (
    _laser_codes,
    _open_segment,
    _WaymoFrames,
    open_segments,
)

log = logging.getLogger(__name__)
