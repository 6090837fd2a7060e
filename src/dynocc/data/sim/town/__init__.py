"""The static part of the simulated world: a seeded, procedural town.

World frame: x east, y north, z up, metres. What lives where:

* ``params``: :class:`TownParams` (grid, road cross-section, terrain and control knobs);
* ``polyline``: :class:`Polyline` (curves parametrised by arc length), fillets;
* ``records``: the built :class:`Town` and its parts (:class:`LaneSegment`,
  :class:`Junction`, :class:`Arm`, :class:`Crosswalk`, :class:`PedestrianEdge`,
  :class:`Road`) with the turn, control and signal codes;
* ``builder``: :func:`build_town` (cached), which runs the builder steps in order:
  ``road_graph`` (roads), ``lane_graph`` (lanes, cul-de-sac loops), ``junctions``
  (control, movements, conflicts), ``pedestrian_network`` (sidewalks, crosswalks),
  ``terrain`` (:class:`TerrainShape`, heightfield with curbs), ``static_layout`` (where
  buildings, walls, hedges, trees, lights and signs go) and ``props`` (their primitives).

Every name of the former single module ``town.py`` is re-exported here.
"""

from dynocc.data.frame import ObjectClass as ObjectClass
from dynocc.data.sim.scene import Heightfield as Heightfield
from dynocc.data.sim.scene import Primitives as Primitives
from dynocc.data.sim.scene import SceneObject as SceneObject
from dynocc.data.sim.town.builder import _TownBuilder as _TownBuilder
from dynocc.data.sim.town.builder import build_town
from dynocc.data.sim.town.junctions import BIG_VEHICLE_CONFLICT_M, CONFLICT_M
from dynocc.data.sim.town.lane_graph import CURVE_WIDENING_M
from dynocc.data.sim.town.params import TownParams
from dynocc.data.sim.town.polyline import Polyline, filleted_polyline
from dynocc.data.sim.town.polyline import _rot90 as _rot90
from dynocc.data.sim.town.polyline import _smoothstep as _smoothstep
from dynocc.data.sim.town.records import (
    CONTROL_ALL_STOP,
    CONTROL_PRIORITY,
    CONTROL_SIGNAL,
    SIGNAL_GREEN,
    SIGNAL_RED,
    SIGNAL_YELLOW,
    TURN_LEFT,
    TURN_RIGHT,
    TURN_STRAIGHT,
    Arm,
    Crosswalk,
    Junction,
    LaneSegment,
    PedestrianEdge,
    Road,
    Town,
)
from dynocc.data.sim.town.terrain import TerrainShape

# fmt: off
__all__ = [
    "Arm", "BIG_VEHICLE_CONFLICT_M", "CONFLICT_M", "CONTROL_ALL_STOP", "CONTROL_PRIORITY",
    "CONTROL_SIGNAL", "CURVE_WIDENING_M", "Crosswalk", "Junction", "LaneSegment",
    "PedestrianEdge", "Polyline", "Road", "SIGNAL_GREEN", "SIGNAL_RED", "SIGNAL_YELLOW",
    "TURN_LEFT", "TURN_RIGHT", "TURN_STRAIGHT", "TerrainShape", "Town", "TownParams",
    "build_town", "filleted_polyline",
]
# fmt: on
