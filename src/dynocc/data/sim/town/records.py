"""The records a built :class:`Town` is made of, and the codes they use.

What a :class:`Town` provides to the traffic model (``dynocc.data.sim.actors``):

* a lane graph of :class:`LaneSegment` (lanes between junctions, connectors through
  junctions including turns, U-turn loops in cul-de-sacs), each a :class:`Polyline`
  centreline with successors and curve speed limits;
* :class:`Junction` records: arms, control (traffic signal, all-way stop, or priority road
  with stop signs on the minor arm), the movement conflict matrix and crosswalks;
* a pedestrian network (sidewalk edges around the blocks and crosswalk edges);
* parking intervals along the curb lanes and standing spots for idle pedestrians;
* the terrain :class:`~dynocc.data.sim.scene.Heightfield` and the static primitives
  (buildings, walls, hedges, street lights, signs, traffic lights, trees) with their
  object table.

World frame: x east, y north, z up, metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dynocc.data.sim.scene import Heightfield, Primitives, SceneObject
from dynocc.data.sim.town.params import TownParams
from dynocc.data.sim.town.polyline import Polyline
from dynocc.data.sim.town.terrain import TerrainShape

TURN_STRAIGHT = "straight"
TURN_LEFT = "left"
TURN_RIGHT = "right"

CONTROL_SIGNAL = "signal"
CONTROL_ALL_STOP = "all_stop"
CONTROL_PRIORITY = "priority"

SIGNAL_GREEN = 0
SIGNAL_YELLOW = 1
SIGNAL_RED = 2


@dataclass
class LaneSegment:
    """One directed piece of the lane graph (vehicles drive along ``centreline``).

    Attributes:
        index: position in ``Town.segments``.
        kind: ``"lane"`` (between junctions), ``"connector"`` (through a junction) or
            ``"loop"`` (U-turn in a cul-de-sac).
        centreline: the path, world frame.
        successors: indices of the segments that may follow.
        lane_index: for lanes and connectors, 0 = innermost lane (next to the centre line),
            ``Road.lanes_per_direction - 1`` = curb lane.
        end_junction: for lanes, the junction whose stop line is this lane's end, else -1.
        start_junction: for lanes, the junction this lane leaves, else -1.
        speed_zones: ``[(s_start, s_end, v_max)]`` curve speed limits along the centreline.
        parking: ``[(s_start, s_end)]`` stretches (arc length of the lane) with a parking
            strip beside it (curb lanes only).
        leads_to_dead_end: a lane that ends in a cul-de-sac loop.
        Connector fields (else -1 / ""): junction, entry_arm, exit_arm, turn,
            entry_lane, exit_lane, movement (index into ``Junction.movements``), rank
            (priority: a movement yields to conflicting movements of higher rank) and
            crosswalks (crosswalk indices the movement drives over).
    """

    index: int
    kind: str
    centreline: Polyline
    successors: list[int] = field(default_factory=list)
    lane_index: int = 0
    road: int = -1
    end_junction: int = -1
    start_junction: int = -1
    speed_zones: list[tuple[float, float, float]] = field(default_factory=list)
    parking: list[tuple[float, float]] = field(default_factory=list)
    leads_to_dead_end: bool = False
    junction: int = -1
    entry_arm: int = -1
    exit_arm: int = -1
    turn: str = ""
    entry_lane: int = -1
    exit_lane: int = -1
    movement: int = -1
    rank: int = 0
    crosswalks: tuple[int, ...] = ()

    @property
    def length(self) -> float:
        return self.centreline.length


@dataclass
class Arm:
    """One road leaving a junction.

    Attributes:
        direction: ``(2,)`` unit vector from the junction centre along the road.
        road: road index. incoming / outgoing: lane segment indices by lane index.
        crosswalk: index into ``Town.crosswalks`` or -1. stop_sign: vehicles arriving on
        this arm must stop. phase: signal phase (0: arms along x, 1: along y).
        major: for priority junctions, the arm belongs to the through road.
    """

    direction: np.ndarray
    road: int
    incoming: list[int] = field(default_factory=list)
    outgoing: list[int] = field(default_factory=list)
    crosswalk: int = -1
    stop_sign: bool = False
    phase: int = 0
    major: bool = False


@dataclass
class Junction:
    """An intersection (3 or 4 arms, arms sorted counter-clockwise by angle).

    Signal timing (``control == "signal"``): phase 0 green for ``green_s[0]``, yellow for
    ``yellow_s``, all red for ``all_red_s``, then the same for phase 1; the cycle starts
    at time ``-offset_s``.
    ``conflicts[a, b]``: movements ``a`` and ``b`` (indices into ``movements``, which hold
    connector segment indices) cross or merge and must not be in the junction together;
    ``big_conflicts`` is the wider version for when either vehicle is long (its body
    sweeps beyond its lane in a turn). ``conflict_clear_s[a, b]``: arc length along movement
    ``a`` past which a vehicle's rear no longer conflicts with ``b`` (same for ``big_``).
    ``stop_setback_m``: junction centre to the stop lines of its arms, from its widest road.
    """

    index: int
    position: np.ndarray
    control: str
    arms: list[Arm] = field(default_factory=list)
    movements: list[int] = field(default_factory=list)
    conflicts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))
    big_conflicts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))
    conflict_clear_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    big_conflict_clear_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    stop_setback_m: float = 0.0
    green_s: tuple[float, float] = (15.0, 15.0)
    yellow_s: float = 3.0
    all_red_s: float = 2.0
    offset_s: float = 0.0

    @property
    def cycle_s(self) -> float:
        return self.green_s[0] + self.green_s[1] + 2.0 * (self.yellow_s + self.all_red_s)

    def signal_state(self, phase: int, time_s: float) -> tuple[int, float]:
        """``(state, green_left_s)`` of signal ``phase`` at ``time_s``.

        ``state`` is ``SIGNAL_GREEN``, ``SIGNAL_YELLOW`` or ``SIGNAL_RED``; ``green_left_s`` is
        the green time left (0 unless green).
        """
        t = (time_s + self.offset_s) % self.cycle_s
        start = 0.0 if phase == 0 else self.green_s[0] + self.yellow_s + self.all_red_s
        t -= start
        if t < 0:
            t += self.cycle_s
        green = self.green_s[phase]
        if t < green:
            return SIGNAL_GREEN, green - t
        if t < green + self.yellow_s:
            return SIGNAL_YELLOW, 0.0
        return SIGNAL_RED, 0.0


@dataclass
class Crosswalk:
    """A pedestrian crossing over arm ``arm`` of junction ``junction``.

    ``edge`` is its pedestrian edge; ``walk_phase`` the signal phase during which
    pedestrians may start crossing (signalised junctions); ``road_width_m`` curb to curb.
    """

    index: int
    junction: int
    arm: int
    edge: int
    walk_phase: int
    road_width_m: float


@dataclass
class PedestrianEdge:
    """A walkable path between two pedestrian nodes (sidewalk stretch or crosswalk)."""

    index: int
    path: Polyline
    start_node: int
    end_node: int
    crosswalk: int = -1


@dataclass
class Road:
    """A road between two junctions (or from a junction to a dead end).

    ``lanes_per_direction`` travel lanes each way, separated by a raised median of
    ``median_width_m`` (0: none) on avenues, each lane ``lane_width_m`` wide;
    ``half_width_m``: centreline to curb (metres).
    """

    index: int
    centreline: Polyline
    start_junction: int
    end_junction: int  # -1 for a dead end
    dead_end_centre: np.ndarray | None = None
    lanes_per_direction: int = 1
    median_width_m: float = 0.0
    lane_width_m: float = 3.5
    half_width_m: float = 0.0
    forward_lanes: list[int] = field(default_factory=list)
    backward_lanes: list[int] = field(default_factory=list)


@dataclass
class Town:
    """The static world. See the module docstring for what each part is for.

    Attributes:
        params: the parameters it was built from. seed: the town seed.
        heightfield: terrain including curbs. terrain_shape: the same without curbs.
        bounds: ``(xmin, ymin, xmax, ymax)`` of the heightfield.
        roads, segments, junctions: road network and lane graph.
        crosswalks, ped_node_xy ``(P, 2)``, ped_edges, ped_node_edges: pedestrian network
            (``ped_node_edges[n]`` lists ``(edge, +1 if the edge starts at n else -1)``).
        standing_spots: ``(Q, 3)`` x, y, heading of places off the walkways where a person
            can stand (driveways, gaps between buildings).
        static_primitives, static_objects: the LiDAR geometry of all static structures;
            ``*_object`` in the primitives index ``static_objects``.
        furniture_xy: ``(F, 2)`` positions of poles and trunks on sidewalks (to keep idle
            pedestrians away from them).
    """

    params: TownParams
    seed: int
    heightfield: Heightfield
    terrain_shape: TerrainShape
    bounds: tuple[float, float, float, float]
    roads: list[Road]
    segments: list[LaneSegment]
    junctions: list[Junction]
    crosswalks: list[Crosswalk]
    ped_node_xy: np.ndarray
    ped_edges: list[PedestrianEdge]
    ped_node_edges: list[list[tuple[int, int]]]
    standing_spots: np.ndarray
    static_primitives: Primitives
    static_objects: list[SceneObject]
    furniture_xy: np.ndarray

    def parking_offset_m(self, lane: int) -> float:
        """Centre of curb lane segment ``lane`` to its parking strip's centre, to the right
        of travel (metres)."""
        road = self.roads[self.segments[lane].road]
        return 0.5 * road.lane_width_m + 0.5 * self.params.parking_width_m

    def lane_segments(self) -> list[LaneSegment]:
        return [seg for seg in self.segments if seg.kind == "lane"]

    def centreline_points(self, step_m: float = 0.5) -> np.ndarray:
        """``(N, 2)`` points along every lane-graph centreline, every ``step_m`` or closer."""
        return np.concatenate([seg.centreline.resampled(step_m) for seg in self.segments])
