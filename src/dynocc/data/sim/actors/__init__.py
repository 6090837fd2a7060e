"""Dynamic agents of the simulated town: vehicles, cyclists, pedestrians and the ego.

World frame (x east, y north, z up), metres, seconds, radians. What lives where:

* ``traffic``: :class:`Traffic`, the lane agents' model (the ego is ``agents[0]``),
  assembled from ``placement`` (setup), ``routing`` (routes on the lane graph),
  ``right_of_way`` (signals, stops, priority, gap acceptance), ``car_following`` (leaders,
  IDM, curve speeds), ``bicycle_model`` (pure pursuit, kinematic bicycle) and ``parking``
  (:class:`ParkedVehicle`, pull-outs and parking manoeuvres);
* ``lane_agent``: :class:`LaneAgent`, the state of one vehicle, cyclist or the ego;
* ``vehicle_types``: :class:`VehicleType`, ``VEHICLE_TYPES`` and the traffic mixes;
* ``constants``: tuning constants and the ego's dimensions;
* ``pedestrians``: :class:`Pedestrians` and their states (``PED_*``);
* ``collision``: :func:`box_penetration` (oriented-box overlap);
* ``shapes``: :class:`ActorBoxes` (label boxes) and :func:`actor_primitives` (LiDAR
  shapes).

Every name of the former single module ``actors.py`` is re-exported here.
"""

from dynocc.data.frame import ObjectClass as ObjectClass
from dynocc.data.sim.actors.collision import box_penetration
from dynocc.data.sim.actors.constants import (
    CYCLIST_OFFSET_M,
    EGO_HEIGHT_M,
    EGO_LENGTH_M,
    EGO_REAR_OVERHANG_M,
    EGO_TRACK_M,
    EGO_WHEELBASE_M,
    EGO_WIDTH_M,
    GAP_ACCEPTANCE_S,
    HARD_SPEED_LIMIT_MPS,
    LEADER_HORIZON_M,
    MAX_BRAKE_MPS2,
    PARK_RAMP_M,
    PATIENCE_S,
    PULL_OUT_LENGTH_M,
    ROUTE_HORIZON_M,
    STOP_HORIZON_M,
    TRACKING_POINT,
)
from dynocc.data.sim.actors.lane_agent import LaneAgent
from dynocc.data.sim.actors.parking import ParkedVehicle
from dynocc.data.sim.actors.pedestrians import (
    PED_CROSSING,
    PED_LATERAL_RANGE_M,
    PED_PAUSED,
    PED_STANDING,
    PED_WAITING,
    PED_WALKING,
    Pedestrian,
    Pedestrians,
)
from dynocc.data.sim.actors.shapes import ActorBoxes, actor_primitives
from dynocc.data.sim.actors.traffic import Traffic
from dynocc.data.sim.actors.vehicle_types import MOVING_MIX, PARKED_MIX, VEHICLE_TYPES, VehicleType
from dynocc.data.sim.actors.vehicle_types import _pick as _pick
from dynocc.data.sim.actors.vehicle_types import _sample_vehicle_dims as _sample_vehicle_dims
from dynocc.data.sim.town import CONTROL_ALL_STOP as CONTROL_ALL_STOP
from dynocc.data.sim.town import CONTROL_SIGNAL as CONTROL_SIGNAL
from dynocc.data.sim.town import SIGNAL_GREEN as SIGNAL_GREEN
from dynocc.data.sim.town import SIGNAL_YELLOW as SIGNAL_YELLOW
from dynocc.data.sim.town import TURN_LEFT as TURN_LEFT
from dynocc.data.sim.town import TURN_RIGHT as TURN_RIGHT
from dynocc.data.sim.town import TURN_STRAIGHT as TURN_STRAIGHT
from dynocc.data.sim.town import Town as Town

# fmt: off
__all__ = [
    "ActorBoxes", "CYCLIST_OFFSET_M", "EGO_HEIGHT_M", "EGO_LENGTH_M", "EGO_REAR_OVERHANG_M",
    "EGO_TRACK_M", "EGO_WHEELBASE_M", "EGO_WIDTH_M", "GAP_ACCEPTANCE_S",
    "HARD_SPEED_LIMIT_MPS", "LEADER_HORIZON_M", "LaneAgent", "MAX_BRAKE_MPS2", "MOVING_MIX",
    "PARKED_MIX", "PARK_RAMP_M", "PATIENCE_S", "PED_CROSSING", "PED_LATERAL_RANGE_M", "PED_PAUSED",
    "PED_STANDING", "PED_WAITING", "PED_WALKING", "PULL_OUT_LENGTH_M", "ParkedVehicle",
    "Pedestrian", "Pedestrians", "ROUTE_HORIZON_M", "STOP_HORIZON_M", "TRACKING_POINT",
    "Traffic", "VEHICLE_TYPES", "VehicleType", "actor_primitives", "box_penetration",
]
# fmt: on
