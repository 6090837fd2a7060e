"""Waymo v2 names: components, laser codes, column names and the columns each component needs.

See ``docs/formats.md``, section "Waymo Open Dataset v2".
"""

from __future__ import annotations

SOURCE = "waymo_v2"
COMPONENTS = ("lidar", "lidar_calibration", "lidar_pose", "lidar_box", "vehicle_pose")
LASER_NAMES = {"TOP": 1, "FRONT": 2, "SIDE_LEFT": 3, "SIDE_RIGHT": 4, "REAR": 5}
TOP = LASER_NAMES["TOP"]
_LASER_LABEL = {code: name for name, code in LASER_NAMES.items()}

KEY_SEGMENT = "key.segment_context_name"
KEY_TIMESTAMP = "key.frame_timestamp_micros"
KEY_LASER = "key.laser_name"
KEY_OBJECT = "key.laser_object_id"


def _ri_column(component: str, return_index: int, part: str) -> str:
    return f"[{component}].range_image_return{return_index}.{part}"


LIDAR_COMPONENT = "LiDARComponent"
POSE_COMPONENT = "LiDARPoseComponent"
CALIB = "[LiDARCalibrationComponent]"
CALIB_EXTRINSIC = f"{CALIB}.extrinsic.transform"
CALIB_INCLINATION_MIN = f"{CALIB}.beam_inclination.min"
CALIB_INCLINATION_MAX = f"{CALIB}.beam_inclination.max"
CALIB_INCLINATION_VALUES = f"{CALIB}.beam_inclination.values"
BOX = "[LiDARBoxComponent]"
BOX_CENTER = tuple(f"{BOX}.box.center.{a}" for a in "xyz")
BOX_SIZE = tuple(f"{BOX}.box.size.{a}" for a in "xyz")
BOX_HEADING = f"{BOX}.box.heading"
BOX_TYPE = f"{BOX}.type"
BOX_SPEED = tuple(f"{BOX}.speed.{a}" for a in "xyz")
VEHICLE_POSE = "[VehiclePoseComponent].world_from_vehicle.transform"

RANGE_CHANNELS = 4
POSE_CHANNELS = 6


def _required_columns(returns: int) -> dict[str, tuple[str, ...]]:
    lidar = [KEY_SEGMENT, KEY_TIMESTAMP, KEY_LASER]
    for r in range(1, returns + 1):
        lidar += [_ri_column(LIDAR_COMPONENT, r, "values"), _ri_column(LIDAR_COMPONENT, r, "shape")]
    return {
        "lidar": tuple(lidar),
        "lidar_calibration": (
            KEY_SEGMENT,
            KEY_LASER,
            CALIB_EXTRINSIC,
            CALIB_INCLINATION_MIN,
            CALIB_INCLINATION_MAX,
            CALIB_INCLINATION_VALUES,
        ),
        "lidar_pose": (
            KEY_SEGMENT,
            KEY_TIMESTAMP,
            KEY_LASER,
            _ri_column(POSE_COMPONENT, 1, "values"),
            _ri_column(POSE_COMPONENT, 1, "shape"),
        ),
        "lidar_box": (
            KEY_SEGMENT,
            KEY_TIMESTAMP,
            KEY_OBJECT,
            *BOX_CENTER,
            *BOX_SIZE,
            BOX_HEADING,
            BOX_TYPE,
        ),
        "vehicle_pose": (KEY_SEGMENT, KEY_TIMESTAMP, VEHICLE_POSE),
    }
