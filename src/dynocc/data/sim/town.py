"""The static part of the simulated world: a seeded, procedural town.

World frame: x east, y north, z up, metres. The road network is a grid of
``blocks_x x blocks_y`` blocks whose road centrelines lie at multiples of ``block_size_m``;
grid corners become curved roads (fillets), a few interior links are removed (so some
interior junctions are T junctions) and a few dead-end stubs with a turning circle
(cul-de-sac) branch off the outer ring.

Road cross-section, from the centreline outwards on each side: ``lanes_per_direction``
travel lanes of ``lane_width_m``, a parking strip of ``parking_width_m`` (parked cars stand
there, against the curb), the curb (a step of ``curb_height_m`` in the heightfield), the
sidewalk of ``sidewalk_width_m`` and then the building line. Traffic drives on the right.

What a :class:`Town` provides to the traffic model (``actors.py``):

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
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from dynocc.data.frame import ObjectClass
from dynocc.data.sim.scene import Heightfield, Primitives, SceneObject

TURN_STRAIGHT = "straight"
TURN_LEFT = "left"
TURN_RIGHT = "right"

CONTROL_SIGNAL = "signal"
CONTROL_ALL_STOP = "all_stop"
CONTROL_PRIORITY = "priority"

CURVE_WIDENING_M = 0.6
CONFLICT_M = 3.2  # movements whose centrelines come closer than this conflict
BIG_VEHICLE_CONFLICT_M = 4.5

SIGNAL_GREEN = 0
SIGNAL_YELLOW = 1
SIGNAL_RED = 2


# --------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TownParams:
    """Everything that shapes the static town (hashable, so built towns can be cached).

    Lengths in metres, slopes dimensionless (rise over run), speeds in m/s.
    """

    blocks_x: int = 3
    blocks_y: int = 3
    block_size_m: float = 75.0
    lane_width_m: float = 3.5
    lanes_per_direction: int = 1
    parking_width_m: float = 2.3
    sidewalk_width_m: float = 3.0
    curb_height_m: float = 0.15
    heightfield_resolution_m: float = 0.15
    terrain_slope: float = 0.02
    terrain_bump_amplitude_m: float = 0.3
    terrain_bump_wavelength_m: float = 45.0
    curve_radius_m: float = 25.0
    num_dead_ends: int = 2
    dead_end_length_m: float = 45.0
    signal_probability: float = 0.65
    speed_limit_mps: float = 13.9
    max_lateral_accel_mps2: float = 2.0

    @property
    def half_road_width_m(self) -> float:
        """Centreline to curb (travel lanes plus parking strip)."""
        return self.lanes_per_direction * self.lane_width_m + self.parking_width_m

    @property
    def stop_setback_m(self) -> float:
        """Junction centre to stop line, along an arm (the crosswalk lies in between)."""
        return self.half_road_width_m + self.sidewalk_width_m + 1.0

    @property
    def pedestrian_offset_m(self) -> float:
        """Road centreline to the centre line of pedestrian paths on the sidewalk."""
        return self.half_road_width_m + 0.55 * self.sidewalk_width_m

    @property
    def furniture_offset_m(self) -> float:
        """Road centreline to poles and street trees (the curb side of the sidewalk)."""
        return self.half_road_width_m + 0.3

    @property
    def parking_offset_m(self) -> float:
        """Curb lane centre to parking strip centre, to the right of travel."""
        return 0.5 * self.lane_width_m + 0.5 * self.parking_width_m

    @property
    def dead_end_disc_radius_m(self) -> float:
        """Radius of the paved turning circle at the end of a dead-end stub."""
        return self.half_road_width_m + 5.0

    @property
    def loop_radius_m(self) -> float:
        """Radius of the U-turn path around the centre of a turning circle."""
        return self.half_road_width_m + 0.7

    def validate(self, owner: str = "TownParams") -> None:
        """Raise ``ValueError`` naming the offending field (as ``owner.field``) and value."""
        checks = [
            ("blocks_x", self.blocks_x, 2 <= self.blocks_x <= 6),
            ("blocks_y", self.blocks_y, 2 <= self.blocks_y <= 6),
            ("lanes_per_direction", self.lanes_per_direction, self.lanes_per_direction in (1, 2)),
            ("lane_width_m", self.lane_width_m, 2.8 <= self.lane_width_m <= 4.5),
            ("parking_width_m", self.parking_width_m, 2.0 <= self.parking_width_m <= 3.0),
            ("sidewalk_width_m", self.sidewalk_width_m, 2.5 <= self.sidewalk_width_m <= 6.0),
            ("curb_height_m", self.curb_height_m, 0.0 <= self.curb_height_m <= 0.3),
            (
                "heightfield_resolution_m",
                self.heightfield_resolution_m,
                0.05 <= self.heightfield_resolution_m <= 0.5,
            ),
            ("terrain_slope", self.terrain_slope, 0.0 <= self.terrain_slope <= 0.08),
            (
                "terrain_bump_amplitude_m",
                self.terrain_bump_amplitude_m,
                0.0 <= self.terrain_bump_amplitude_m <= 2.0,
            ),
            (
                "terrain_bump_wavelength_m",
                self.terrain_bump_wavelength_m,
                10.0 <= self.terrain_bump_wavelength_m <= 500.0,
            ),
            ("num_dead_ends", self.num_dead_ends, 0 <= self.num_dead_ends <= 8),
            ("dead_end_length_m", self.dead_end_length_m, 30.0 <= self.dead_end_length_m <= 120.0),
            ("signal_probability", self.signal_probability, 0.0 <= self.signal_probability <= 1.0),
            ("speed_limit_mps", self.speed_limit_mps, 3.0 <= self.speed_limit_mps <= 15.0),
            (
                "max_lateral_accel_mps2",
                self.max_lateral_accel_mps2,
                0.5 <= self.max_lateral_accel_mps2 <= 5.0,
            ),
        ]
        for name, value, ok in checks:
            if not ok:
                raise ValueError(f"{owner}.{name}={value!r} is out of range")
        min_block = max(self.stop_setback_m + self.curve_radius_m, 2.0 * self.stop_setback_m) + 20.0
        if not self.block_size_m >= min_block:
            raise ValueError(
                f"{owner}.block_size_m={self.block_size_m!r} is too small "
                f"(needs >= {min_block:.1f} m for this cross-section and curve radius)"
            )
        if not self.curve_radius_m > self.pedestrian_offset_m + 2.0:
            raise ValueError(
                f"{owner}.curve_radius_m={self.curve_radius_m!r} is too small "
                f"(needs > {self.pedestrian_offset_m + 2.0:.1f} m)"
            )
        if self.lanes_per_direction != 1 and self.num_dead_ends:
            raise ValueError(
                f"{owner}.num_dead_ends={self.num_dead_ends!r} needs lanes_per_direction=1"
            )


# --------------------------------------------------------------------------------------
# Polylines
# --------------------------------------------------------------------------------------


def _rot90(v: np.ndarray) -> np.ndarray:
    """Rotate 2-vectors (..., 2) by +90 degrees (to the left)."""
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


class Polyline:
    """A 2D piecewise-linear curve parametrised by arc length ``s`` (metres, world frame).

    Attributes:
        points: ``(K, 2)`` vertices. s: ``(K,)`` arc length at each vertex.
        directions: ``(K-1, 2)`` unit direction of each piece. length: total length.
    Scalar evaluation (:meth:`pose_at`) is pure Python for speed inside per-agent loops;
    beyond either end the curve is extended along its end pieces.
    """

    __slots__ = ("points", "s", "directions", "length", "_s", "_x", "_y", "_dx", "_dy", "_n", "_kappa")

    def __init__(self, points: np.ndarray):
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(pts) > 1:
            step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            keep = np.concatenate([[True], step > 1e-6])
            pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a polyline needs two distinct points")
        pieces = np.diff(pts, axis=0)
        lengths = np.linalg.norm(pieces, axis=1)
        self.points = pts
        self.s = np.concatenate([[0.0], np.cumsum(lengths)])
        self.directions = pieces / lengths[:, None]
        self.length = float(self.s[-1])
        self._s = self.s.tolist()
        self._x = pts[:, 0].tolist()
        self._y = pts[:, 1].tolist()
        self._dx = self.directions[:, 0].tolist()
        self._dy = self.directions[:, 1].tolist()
        self._n = len(pts) - 1
        self._kappa = None

    def curvature_at(self, s: float) -> float:
        """Signed curvature (1/m, positive turning left) of the piece containing ``s``."""
        if self._kappa is None:
            kappa = self.signed_curvature()
            self._kappa = (0.5 * (kappa[:-1] + kappa[1:])).tolist()
        i = bisect.bisect_right(self._s, s) - 1
        return self._kappa[min(max(i, 0), self._n - 1)]

    def pose_at(self, s: float) -> tuple[float, float, float, float]:
        """``(x, y, dx, dy)``: point and unit tangent at arc length ``s`` (scalar)."""
        i = bisect.bisect_right(self._s, s) - 1
        if i < 0:
            i = 0
        elif i >= self._n:
            i = self._n - 1
        t = s - self._s[i]
        dx = self._dx[i]
        dy = self._dy[i]
        return self._x[i] + t * dx, self._y[i] + t * dy, dx, dy

    def points_at(self, s: np.ndarray) -> np.ndarray:
        """``(N, 2)`` points at arc lengths ``s`` ``(N,)`` (clamped to the curve)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        return np.stack(
            [np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])],
            axis=-1,
        )

    def tangents_at(self, s: np.ndarray) -> np.ndarray:
        """``(N, 2)`` unit tangents at arc lengths ``s``."""
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, self._n - 1)
        return self.directions[i]

    def reversed(self) -> Polyline:
        return Polyline(self.points[::-1])

    def offset(self, lateral_m) -> Polyline:
        """Parallel curve, ``lateral_m`` to the left (negative: right), mitred at vertices.

        ``lateral_m`` is a scalar or a ``(K,)`` array with one offset per vertex.
        """
        lateral_m = np.broadcast_to(np.asarray(lateral_m, dtype=np.float64), (len(self.points),))[:, None]
        normals = _rot90(self.directions)
        vertex_normals = np.empty_like(self.points)
        vertex_normals[0] = normals[0]
        vertex_normals[-1] = normals[-1]
        if len(self.points) > 2:
            bisector = normals[:-1] + normals[1:]
            bisector /= np.linalg.norm(bisector, axis=1, keepdims=True)
            miter = 1.0 / np.maximum(np.sum(bisector * normals[:-1], axis=1), 0.3)
            vertex_normals[1:-1] = bisector * miter[:, None]
        return Polyline(self.points + lateral_m * vertex_normals)

    def trimmed(self, s_start: float, s_end: float) -> Polyline:
        """The piece between arc lengths ``s_start < s_end``."""
        inner = (self.s > s_start) & (self.s < s_end)
        pts = np.concatenate(
            [self.points_at(np.array([s_start])), self.points[inner], self.points_at(np.array([s_end]))]
        )
        return Polyline(pts)

    def resampled(self, step_m: float) -> np.ndarray:
        """``(N, 2)`` points every ``step_m`` or closer, including both ends."""
        n = max(2, int(math.ceil(self.length / step_m)) + 1)
        return self.points_at(np.linspace(0.0, self.length, n))

    def signed_curvature(self) -> np.ndarray:
        """``(K,)`` curvature estimate at each vertex, 1/m, positive turning left (0 at the ends)."""
        kappa = np.zeros(len(self.points))
        if len(self.points) > 2:
            d0 = self.directions[:-1]
            d1 = self.directions[1:]
            turn = np.arctan2(d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0], np.sum(d0 * d1, axis=1))
            seg = np.diff(self.s)
            kappa[1:-1] = turn / (0.5 * (seg[:-1] + seg[1:]))
        return kappa

    def curvature(self) -> np.ndarray:
        """``(K,)`` unsigned curvature estimate at each vertex, 1/m (0 at the ends)."""
        return np.abs(self.signed_curvature())


def filleted_polyline(waypoints: list[np.ndarray], radius_m: float, step_m: float = 1.0) -> Polyline:
    """A polyline through ``waypoints`` with every inner corner replaced by a circular arc.

    ``radius_m`` is reduced where a corner's neighbouring pieces are too short.
    Arcs are sampled every ``step_m`` metres of arc or closer.
    """
    wps = [np.asarray(w, dtype=np.float64) for w in waypoints]
    out = [wps[0]]
    for i in range(1, len(wps) - 1):
        prev, corner, nxt = wps[i - 1], wps[i], wps[i + 1]
        d_in = corner - prev
        d_out = nxt - corner
        len_in = np.linalg.norm(d_in)
        len_out = np.linalg.norm(d_out)
        d_in /= len_in
        d_out /= len_out
        cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
        angle = math.atan2(cross, float(np.dot(d_in, d_out)))
        if abs(angle) < 1e-4:
            out.append(corner)
            continue
        r = min(radius_m, 0.99 * min(len_in, len_out) / math.tan(abs(angle) / 2))
        tangent = r * math.tan(abs(angle) / 2)
        start = corner - tangent * d_in
        side = _rot90(d_in) if angle > 0 else -_rot90(d_in)
        centre = start + r * side
        a0 = math.atan2(start[1] - centre[1], start[0] - centre[0])
        n = max(2, int(math.ceil(r * abs(angle) / step_m)) + 1)
        for t in np.linspace(0.0, angle, n):
            out.append(centre + r * np.array([math.cos(a0 + t), math.sin(a0 + t)]))
    out.append(wps[-1])
    return Polyline(np.array(out))


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# --------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------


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
            ``lanes_per_direction - 1`` = curb lane.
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
    """A road between two junctions (or from a junction to a dead end)."""

    index: int
    centreline: Polyline
    start_junction: int
    end_junction: int  # -1 for a dead end
    dead_end_centre: np.ndarray | None = None
    forward_lanes: list[int] = field(default_factory=list)
    backward_lanes: list[int] = field(default_factory=list)


class TerrainShape:
    """The smooth ground ``z = slope . (x, y) + sum of cosine bumps`` (no curbs), metres."""

    def __init__(self, gradient: np.ndarray, wave_vectors: np.ndarray, phases: np.ndarray,
                 amplitudes: np.ndarray, z_offset: float):
        self.gradient = gradient  # (2,)
        self.wave_vectors = wave_vectors  # (C, 2) rad/m
        self.phases = phases  # (C,)
        self.amplitudes = amplitudes  # (C,)
        self.z_offset = z_offset

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        arg = x[..., None] * self.wave_vectors[:, 0] + y[..., None] * self.wave_vectors[:, 1] + self.phases
        return (
            self.gradient[0] * x + self.gradient[1] * y + np.sum(self.amplitudes * np.cos(arg), axis=-1)
            + self.z_offset
        )

    def gradient_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``(..., 2)`` terrain gradient ``(dz/dx, dz/dy)``."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        arg = x[..., None] * self.wave_vectors[:, 0] + y[..., None] * self.wave_vectors[:, 1] + self.phases
        s = -self.amplitudes * np.sin(arg)
        return np.stack(
            [self.gradient[0] + s @ self.wave_vectors[:, 0], self.gradient[1] + s @ self.wave_vectors[:, 1]],
            axis=-1,
        )

    def grid(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """``(len(xs), len(ys))`` float32 heights on a grid, via a separable product."""
        kx = self.wave_vectors[:, 0]
        ky = self.wave_vectors[:, 1]
        ax = xs[:, None] * kx + self.phases
        ay = ys[:, None] * ky
        left = np.concatenate([self.amplitudes * np.cos(ax), -self.amplitudes * np.sin(ax)], axis=1)
        right = np.concatenate([np.cos(ay), np.sin(ay)], axis=1).T
        h = left.astype(np.float32) @ right.astype(np.float32)  # float32 keeps memory low
        h += (self.gradient[0] * xs + self.z_offset).astype(np.float32)[:, None]
        h += (self.gradient[1] * ys).astype(np.float32)[None, :]
        return h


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

    def lane_segments(self) -> list[LaneSegment]:
        return [seg for seg in self.segments if seg.kind == "lane"]

    def centreline_points(self, step_m: float = 0.5) -> np.ndarray:
        """``(N, 2)`` points along every lane-graph centreline, every ``step_m`` or closer."""
        return np.concatenate([seg.centreline.resampled(step_m) for seg in self.segments])


# --------------------------------------------------------------------------------------
# Building the town
# --------------------------------------------------------------------------------------


@lru_cache(maxsize=2)
def build_town(params: TownParams, seed: int) -> Town:
    """Build (or fetch from a small cache) the town for ``params`` and ``seed``.

    Deterministic: all randomness comes from ``np.random.default_rng([seed, 0x7041])``.
    The returned town is shared between callers and must be treated as read-only.
    """
    params.validate()
    rng = np.random.default_rng([int(seed), 0x7041])
    builder = _TownBuilder(params, rng)
    return builder.build(int(seed))


class _TownBuilder:
    def __init__(self, params: TownParams, rng: np.random.Generator):
        self.p = params
        self.rng = rng
        self.roads: list[Road] = []
        self.segments: list[LaneSegment] = []
        self.junctions: list[Junction] = []
        self.crosswalks: list[Crosswalk] = []
        self.ped_nodes: list[np.ndarray] = []
        self.ped_edges: list[PedestrianEdge] = []
        self.corner_nodes: dict[tuple[int, int], int] = {}  # (junction, corner) -> ped node
        self.corner_gaps: dict[tuple[int, int], float] = {}

    # ---- road graph -------------------------------------------------------------------

    def _grid_graph(self):
        p = self.p
        bx, by = p.blocks_x, p.blocks_y
        nodes = [(i, j) for i in range(bx + 1) for j in range(by + 1)]
        adjacency: dict[tuple[int, int], set] = {n: set() for n in nodes}
        for i, j in nodes:
            if i < bx:
                adjacency[(i, j)].add((i + 1, j))
                adjacency[(i + 1, j)].add((i, j))
            if j < by:
                adjacency[(i, j)].add((i, j + 1))
                adjacency[(i, j + 1)].add((i, j))

        def interior(n):
            return 0 < n[0] < bx and 0 < n[1] < by

        candidates = sorted(
            {tuple(sorted((a, b))) for a in nodes for b in adjacency[a] if interior(a) and interior(b)}
        )
        order = self.rng.permutation(len(candidates))
        to_remove = max(1, len(candidates) // 4) if candidates else 0
        removed = 0
        for k in order:
            if removed >= to_remove:
                break
            a, b = candidates[k]
            if len(adjacency[a]) > 3 and len(adjacency[b]) > 3:
                adjacency[a].discard(b)
                adjacency[b].discard(a)
                removed += 1

        boundary = [n for n in nodes if not interior(n) and len(adjacency[n]) == 3]
        stubs: dict[tuple[int, int], np.ndarray] = {}
        order = self.rng.permutation(len(boundary))
        for k in order:
            if len(stubs) >= p.num_dead_ends:
                break
            n = boundary[k]
            if any(abs(n[0] - m[0]) + abs(n[1] - m[1]) <= 1 for m in stubs):
                continue
            if n[0] == 0:
                direction = np.array([-1.0, 0.0])
            elif n[0] == bx:
                direction = np.array([1.0, 0.0])
            elif n[1] == 0:
                direction = np.array([0.0, -1.0])
            else:
                direction = np.array([0.0, 1.0])
            stubs[n] = direction
        return nodes, adjacency, stubs

    def _node_xy(self, n) -> np.ndarray:
        return np.array([n[0] * self.p.block_size_m, n[1] * self.p.block_size_m], dtype=np.float64)

    def _build_roads(self):
        p = self.p
        nodes, adjacency, stubs = self._grid_graph()
        degree = {n: len(adjacency[n]) + (1 if n in stubs else 0) for n in nodes}
        junction_nodes = [n for n in nodes if degree[n] >= 3]
        junction_id = {}
        for n in junction_nodes:
            junction_id[n] = len(self.junctions)
            self.junctions.append(Junction(len(self.junctions), self._node_xy(n), CONTROL_ALL_STOP))

        visited_edges = set()
        for n in junction_nodes:
            for m in sorted(adjacency[n]):
                if tuple(sorted((n, m))) in visited_edges:
                    continue
                chain = [n, m]
                visited_edges.add(tuple(sorted((n, m))))
                while degree[chain[-1]] < 3:
                    cur = chain[-1]
                    nxt = [x for x in sorted(adjacency[cur]) if x != chain[-2]][0]
                    visited_edges.add(tuple(sorted((cur, nxt))))
                    chain.append(nxt)
                centreline = filleted_polyline([self._node_xy(c) for c in chain], p.curve_radius_m)
                if len(chain) > 2:
                    centreline = Polyline(centreline.resampled(1.0))
                self.roads.append(
                    Road(len(self.roads), centreline, junction_id[chain[0]], junction_id[chain[-1]])
                )
        for n, direction in stubs.items():
            start = self._node_xy(n)
            end = start + p.dead_end_length_m * direction
            self.roads.append(
                Road(len(self.roads), Polyline(np.array([start, end])), junction_id[n], -1, end)
            )

    # ---- lane graph -------------------------------------------------------------------

    def _add_segment(self, **kwargs) -> LaneSegment:
        seg = LaneSegment(index=len(self.segments), **kwargs)
        self.segments.append(seg)
        return seg

    def _speed_zones(self, line: Polyline) -> list[tuple[float, float, float]]:
        kappa = line.curvature()
        curved = kappa > 1.0 / 60.0
        zones = []
        k = 0
        n = len(kappa)
        while k < n:
            if not curved[k]:
                k += 1
                continue
            j = k
            while j + 1 < n and curved[j + 1]:
                j += 1
            kmax = float(np.max(kappa[k : j + 1]))
            v = min(self.p.speed_limit_mps, math.sqrt(self.p.max_lateral_accel_mps2 / kmax))
            zones.append((float(line.s[max(k - 1, 0)]), float(line.s[min(j + 1, n - 1)]), v))
            k = j + 1
        return zones

    def _parking_stretches(self, line: Polyline, end_margin_m: float) -> list[tuple[float, float]]:
        """Straight stretches of a curb lane, away from junctions and curves."""
        kappa = line.curvature()
        bends = [float(line.s[i]) for i in range(1, len(kappa) - 1) if kappa[i] > 1e-3]
        breaks = [0.0] + bends + [line.length]
        stretches = []
        for a, b in zip(breaks[:-1], breaks[1:]):
            a0 = a + (6.0 if a > 0 else 14.0)  # long vehicles turning in swing wide
            b0 = b - (6.0 if b < line.length else end_margin_m)
            if b0 - a0 > 6.0:
                stretches.append((a0, b0))
        return stretches

    def _curve_widening(self, line: Polyline) -> np.ndarray | float:
        """Extra outward lane offset (m, per vertex) on road curves, where parking is absent,
        so long vehicles meeting in a curve keep clear of each other."""
        kappa = line.curvature()
        if not np.any(kappa > 1e-3):
            return 0.0
        bend_s = line.s[kappa > 1e-3]
        # Distance of every vertex to the nearest curved vertex, blended over 12 m.
        dist = np.min(np.abs(line.s[:, None] - bend_s[None, :]), axis=1)
        return CURVE_WIDENING_M * (1.0 - _smoothstep(dist / 12.0))

    def _build_lanes(self):
        p = self.p
        w = p.lane_width_m
        nl = p.lanes_per_direction
        loop_join = 10.0  # metres before a turning-circle centre where a lane meets the loop
        for road in self.roads:
            for forward in (True, False):
                line = road.centreline if forward else road.centreline.reversed()
                if road.end_junction < 0:
                    from_j = road.start_junction if forward else -1
                    to_j = -1 if forward else road.start_junction
                else:
                    from_j = road.start_junction if forward else road.end_junction
                    to_j = road.end_junction if forward else road.start_junction
                start_setback = p.stop_setback_m if from_j >= 0 else loop_join
                end_setback = p.stop_setback_m if to_j >= 0 else loop_join
                ids = []
                widen = self._curve_widening(line)
                for k in range(nl):
                    lane_line = line.offset(-(k + 0.5) * w - widen)
                    lane_line = lane_line.trimmed(start_setback, lane_line.length - end_setback)
                    curb = k == nl - 1
                    seg = self._add_segment(
                        kind="lane",
                        centreline=lane_line,
                        lane_index=k,
                        road=road.index,
                        end_junction=to_j,
                        start_junction=from_j,
                        speed_zones=self._speed_zones(lane_line),
                        parking=self._parking_stretches(lane_line, 8.0 if to_j >= 0 else 12.0)
                        if curb
                        else [],
                        leads_to_dead_end=to_j < 0,
                    )
                    ids.append(seg.index)
                (road.forward_lanes if forward else road.backward_lanes).extend(ids)

        for road in self.roads:
            if road.end_junction >= 0:
                continue
            # A U-turn loop around the turning-circle centre, counter-clockwise.
            centre = road.dead_end_centre
            d = road.centreline.directions[0]
            left = _rot90(d)
            r = p.loop_radius_m
            half = 0.5 * w
            along_in = np.linspace(-loop_join, 0.0, 21)
            lat_in = -half + (-r + half) * _smoothstep((along_in + loop_join) / loop_join)
            theta = np.linspace(-math.pi / 2, math.pi / 2, int(math.ceil(math.pi * r / 0.5)) + 1)
            along_out = np.linspace(0.0, -loop_join, 21)
            lat_out = half + (r - half) * (1.0 - _smoothstep(-along_out / loop_join))
            pts = np.concatenate(
                [
                    centre + along_in[:, None] * d + lat_in[:, None] * left,
                    centre + (r * np.cos(theta))[:, None] * d + (r * np.sin(theta))[:, None] * left,
                    centre + along_out[:, None] * d + lat_out[:, None] * left,
                ]
            )
            loop_line = Polyline(pts)
            loop = self._add_segment(
                kind="loop", centreline=loop_line, road=road.index, speed_zones=self._speed_zones(loop_line)
            )
            inbound = road.forward_lanes[0]
            outbound = road.backward_lanes[0]
            self.segments[inbound].successors.append(loop.index)
            loop.successors.append(outbound)

    def _build_junctions(self):
        p = self.p
        for road in self.roads:
            ends = [(road.start_junction, True)]
            if road.end_junction >= 0:
                ends.append((road.end_junction, False))
            for j, at_start in ends:
                line = road.centreline if at_start else road.centreline.reversed()
                arm = Arm(direction=line.directions[0].copy(), road=road.index)
                arm.outgoing = list(road.forward_lanes if at_start else road.backward_lanes)
                arm.incoming = list(road.backward_lanes if at_start else road.forward_lanes)
                self.junctions[j].arms.append(arm)
        for junction in self.junctions:
            junction.arms.sort(key=lambda a: math.atan2(a.direction[1], a.direction[0]) % (2 * math.pi))
            for arm in junction.arms:
                arm.phase = 0 if abs(arm.direction[0]) > 0.5 else 1
            n_arms = len(junction.arms)
            if n_arms == 4:
                if self.rng.random() < p.signal_probability:
                    junction.control = CONTROL_SIGNAL
                    junction.green_s = (float(self.rng.uniform(12, 20)), float(self.rng.uniform(12, 20)))
                    junction.offset_s = float(self.rng.uniform(0, junction.cycle_s))
                else:
                    junction.control = CONTROL_ALL_STOP
                    for arm in junction.arms:
                        arm.stop_sign = True
            else:
                junction.control = CONTROL_PRIORITY
                for a in range(n_arms):
                    for b in range(a + 1, n_arms):
                        if np.dot(junction.arms[a].direction, junction.arms[b].direction) < -0.99:
                            junction.arms[a].major = junction.arms[b].major = True
                if not any(arm.major for arm in junction.arms):
                    junction.control = CONTROL_ALL_STOP
                for arm in junction.arms:
                    arm.stop_sign = not arm.major

        self._build_pedestrian_corners()
        for junction in self.junctions:
            self._build_movements(junction)

    def _build_movements(self, junction: Junction):
        p = self.p
        nl = p.lanes_per_direction
        rank_of = {}
        for ai, arm_in in enumerate(junction.arms):
            d_in = -arm_in.direction
            for k, lane_in in enumerate(arm_in.incoming):
                options = []
                for ao, arm_out in enumerate(junction.arms):
                    if ao == ai:
                        continue
                    d_out = arm_out.direction
                    cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
                    dot = float(np.dot(d_in, d_out))
                    if dot > 0.7:
                        turn = TURN_STRAIGHT
                    elif cross > 0.7:
                        turn = TURN_LEFT
                    elif cross < -0.7:
                        turn = TURN_RIGHT
                    else:
                        continue
                    options.append((ao, turn))
                allowed = [
                    o
                    for o in options
                    if nl == 1
                    or o[1] == TURN_STRAIGHT
                    or (o[1] == TURN_LEFT and k == 0)
                    or (o[1] == TURN_RIGHT and k == nl - 1)
                ]
                if not allowed:
                    allowed = options
                for ao, turn in allowed:
                    arm_out = junction.arms[ao]
                    k_out = k if turn == TURN_STRAIGHT else (0 if turn == TURN_LEFT else nl - 1)
                    k_out = min(k_out, len(arm_out.outgoing) - 1)
                    lane_out = arm_out.outgoing[k_out]
                    line = self._connector_line(self.segments[lane_in].centreline, self.segments[lane_out].centreline)
                    if junction.control == CONTROL_SIGNAL:
                        rank = 1 if turn == TURN_LEFT else 2
                    elif junction.control == CONTROL_PRIORITY:
                        rank = (2 if turn == TURN_LEFT else 3) if arm_in.major else 1
                    else:
                        rank = 1
                    crosswalks = tuple(
                        c for c in (arm_in.crosswalk, arm_out.crosswalk) if c >= 0
                    )
                    seg = self._add_segment(
                        kind="connector",
                        centreline=line,
                        successors=[lane_out],
                        lane_index=k_out,
                        junction=junction.index,
                        entry_arm=ai,
                        exit_arm=ao,
                        turn=turn,
                        entry_lane=lane_in,
                        exit_lane=lane_out,
                        movement=len(junction.movements),
                        rank=rank,
                        crosswalks=crosswalks,
                        speed_zones=self._speed_zones(line),
                    )
                    rank_of[seg.index] = rank
                    junction.movements.append(seg.index)
                    self.segments[lane_in].successors.append(seg.index)
        m = len(junction.movements)
        samples = [self.segments[s].centreline.resampled(0.5) for s in junction.movements]
        conflicts = np.zeros((m, m), dtype=bool)
        big_conflicts = np.zeros((m, m), dtype=bool)
        clear = np.zeros((m, m))
        big_clear = np.zeros((m, m))
        for a in range(m):
            for b in range(m):
                sa = self.segments[junction.movements[a]]
                sb = self.segments[junction.movements[b]]
                if a == b or sa.entry_lane == sb.entry_lane:
                    continue
                dist = np.min(np.linalg.norm(samples[a][:, None, :] - samples[b][None, :, :], axis=-1), axis=1)
                s_a = np.linspace(0.0, sa.length, len(samples[a]))
                conflicts[a, b] = np.any(dist < CONFLICT_M)
                big_conflicts[a, b] = np.any(dist < BIG_VEHICLE_CONFLICT_M)
                if conflicts[a, b]:
                    clear[a, b] = s_a[dist < CONFLICT_M].max()
                if big_conflicts[a, b]:
                    big_clear[a, b] = s_a[dist < BIG_VEHICLE_CONFLICT_M].max()
        junction.conflicts = conflicts
        junction.big_conflicts = big_conflicts
        junction.conflict_clear_s = clear
        junction.big_conflict_clear_s = big_clear

    @staticmethod
    def _connector_line(lane_in: Polyline, lane_out: Polyline) -> Polyline:
        p0 = lane_in.points[-1]
        d0 = lane_in.directions[-1]
        p1 = lane_out.points[0]
        d1 = lane_out.directions[0]
        cross = d0[0] * d1[1] - d0[1] * d1[0]
        if abs(cross) < 1e-6:
            return Polyline(np.array([p0, p1]))
        # p0 + a d0 = p1 - b d1
        matrix = np.array([[d0[0], d1[0]], [d0[1], d1[1]]])
        a, b = np.linalg.solve(matrix, p1 - p0)
        corner = p0 + a * d0
        radius = min(a, b) * math.tan((math.pi - math.acos(np.clip(np.dot(-d0, d1), -1, 1))) / 2)
        line = filleted_polyline([p0, corner, p1], radius, step_m=0.5)
        # Densify straight lead-ins so projections onto the path stay accurate.
        return Polyline(line.resampled(0.5))

    # ---- pedestrians ------------------------------------------------------------------

    def _add_ped_node(self, xy: np.ndarray) -> int:
        self.ped_nodes.append(np.asarray(xy, dtype=np.float64))
        return len(self.ped_nodes) - 1

    def _add_ped_edge(self, points: np.ndarray, a: int, b: int, crosswalk: int = -1) -> int:
        edge = PedestrianEdge(len(self.ped_edges), Polyline(points), a, b, crosswalk)
        self.ped_edges.append(edge)
        return edge.index

    def _build_pedestrian_corners(self):
        """Corner nodes of every junction and the crosswalks over its arms."""
        c = self.p.pedestrian_offset_m
        for junction in self.junctions:
            arms = junction.arms
            n = len(arms)
            for k in range(n):
                u1 = arms[k].direction
                u2 = arms[(k + 1) % n].direction
                gap = (math.atan2(u2[1], u2[0]) - math.atan2(u1[1], u1[0])) % (2 * math.pi)
                if abs(gap - math.pi / 2) < 0.1:
                    xy = junction.position + c * (u1 + u2)
                else:
                    xy = junction.position + c * _rot90(u1)
                self.corner_nodes[(junction.index, k)] = self._add_ped_node(xy)
                self.corner_gaps[(junction.index, k)] = gap
            for k in range(n):
                right = (k - 1) % n
                if abs(self.corner_gaps[(junction.index, right)] - math.pi / 2) > 0.1:
                    continue
                if abs(self.corner_gaps[(junction.index, k)] - math.pi / 2) > 0.1:
                    continue
                a = self.corner_nodes[(junction.index, right)]
                b = self.corner_nodes[(junction.index, k)]
                cw_index = len(self.crosswalks)
                edge = self._add_ped_edge(np.array([self.ped_nodes[a], self.ped_nodes[b]]), a, b, cw_index)
                self.crosswalks.append(
                    Crosswalk(
                        cw_index,
                        junction.index,
                        k,
                        edge,
                        walk_phase=1 - arms[k].phase,
                        road_width_m=2.0 * self.p.half_road_width_m,
                    )
                )
                arms[k].crosswalk = cw_index

    def _arm_index(self, junction: int, road: int, at_start: bool) -> int:
        road_obj = self.roads[road]
        line = road_obj.centreline if at_start else road_obj.centreline.reversed()
        d = line.directions[0]
        for k, arm in enumerate(self.junctions[junction].arms):
            if arm.road == road and np.dot(arm.direction, d) > 0.99:
                return k
        raise RuntimeError("arm not found")

    def _corner_trim(self, junction: int, corner: int) -> float:
        gap = self.corner_gaps[(junction, corner)]
        return self.p.pedestrian_offset_m / math.tan(gap / 2)

    def _build_sidewalks(self):
        c = self.p.pedestrian_offset_m
        for road in self.roads:
            line = road.centreline
            ja = road.start_junction
            ka = self._arm_index(ja, road.index, True)
            na = len(self.junctions[ja].arms)
            if road.end_junction >= 0:
                jb = road.end_junction
                kb = self._arm_index(jb, road.index, False)
                nb = len(self.junctions[jb].arms)
                for side in (+1, -1):
                    corner_a = ka if side > 0 else (ka - 1) % na
                    corner_b = (kb - 1) % nb if side > 0 else kb
                    path = line.offset(side * c)
                    path = path.trimmed(self._corner_trim(ja, corner_a), path.length - self._corner_trim(jb, corner_b))
                    self._add_ped_edge(
                        path.points, self.corner_nodes[(ja, corner_a)], self.corner_nodes[(jb, corner_b)]
                    )
            else:
                # Right side out to the turning circle, around it, and back on the left side.
                d = line.directions[0]
                left = _rot90(d)
                centre = road.dead_end_centre
                ring = self.p.dead_end_disc_radius_m + 0.55 * self.p.sidewalk_width_m
                along_join = line.length - math.sqrt(ring**2 - c**2)
                t_right = self._corner_trim(ja, (ka - 1) % na)
                t_left = self._corner_trim(ja, ka)
                start = self.junctions[ja].position
                phi0 = math.atan2(-c, along_join - line.length)  # in (-pi, -pi/2)
                phis = np.linspace(phi0, -phi0, 80)
                ring_pts = centre + ring * (np.cos(phis)[:, None] * d + np.sin(phis)[:, None] * left)
                pts = np.concatenate(
                    [
                        [start + t_right * d - c * left],
                        ring_pts,
                        [start + t_left * d + c * left],
                    ]
                )
                a = self.corner_nodes[(ja, (ka - 1) % na)]
                b = self.corner_nodes[(ja, ka)]
                self._add_ped_edge(pts, a, b)

    # ---- terrain ----------------------------------------------------------------------

    def _terrain(self):
        p = self.p
        res = p.heightfield_resolution_m
        hw = p.half_road_width_m
        cut = hw + p.sidewalk_width_m + 1.0
        all_pts = [r.centreline.points for r in self.roads]
        pts = np.concatenate(all_pts)
        margin = hw + p.sidewalk_width_m + 26.0
        xmin, ymin = pts.min(axis=0) - margin
        xmax, ymax = pts.max(axis=0) + margin
        xmin = math.floor(xmin / res) * res
        ymin = math.floor(ymin / res) * res
        nx = int(math.ceil((xmax - xmin) / res)) + 1
        ny = int(math.ceil((ymax - ymin) / res)) + 1
        xs = xmin + res * np.arange(nx)
        ys = ymin + res * np.arange(ny)

        # Distance from every sample to the nearest road centreline (capped), and discs.
        road_dist = np.full((nx, ny), np.inf, dtype=np.float32)
        pieces = []
        for road in self.roads:
            q = road.centreline.points
            for a, b in zip(q[:-1], q[1:]):
                pieces.append((a, b, 0.0))
            if road.dead_end_centre is not None:
                c = road.dead_end_centre
                pieces.append((c, c, p.dead_end_disc_radius_m - hw))
        for a, b, extra in pieces:
            lo = np.minimum(a, b) - cut - extra
            hi = np.maximum(a, b) + cut + extra
            i0 = max(0, int((lo[0] - xmin) / res))
            i1 = min(nx, int((hi[0] - xmin) / res) + 2)
            j0 = max(0, int((lo[1] - ymin) / res))
            j1 = min(ny, int((hi[1] - ymin) / res) + 2)
            if i0 >= i1 or j0 >= j1:
                continue
            gx = xs[i0:i1, None] - a[0]
            gy = ys[None, j0:j1] - a[1]
            ab = b - a
            denom = float(ab @ ab)
            if denom > 0:
                t = np.clip((gx * ab[0] + gy * ab[1]) / denom, 0.0, 1.0)
            else:
                t = 0.0
            d = np.sqrt((gx - t * ab[0]) ** 2 + (gy - t * ab[1]) ** 2) - extra
            np.minimum(road_dist[i0:i1, j0:j1], d.astype(np.float32), out=road_dist[i0:i1, j0:j1])

        # Smooth ground: a plane of random direction plus a few long cosine bumps.
        slope_dir = self.rng.uniform(0, 2 * math.pi)
        slope = p.terrain_slope * self.rng.uniform(0.6, 1.2)
        gradient = slope * np.array([math.cos(slope_dir), math.sin(slope_dir)])
        n_waves = 6
        wavelengths = p.terrain_bump_wavelength_m * self.rng.uniform(0.8, 1.6, n_waves)
        angles = self.rng.uniform(0, 2 * math.pi, n_waves)
        wave_vectors = (2 * math.pi / wavelengths)[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        phases = self.rng.uniform(0, 2 * math.pi, n_waves)
        amplitudes = np.full(n_waves, p.terrain_bump_amplitude_m * math.sqrt(2.0 / n_waves) * 0.7)
        centre = np.array([0.5 * (xmin + xmax), 0.5 * (ymin + ymax)])
        shape = TerrainShape(gradient, wave_vectors, phases, amplitudes, 0.0)
        shape.z_offset = -float(shape.height(centre[0], centre[1]))
        heights = shape.grid(xs, ys)
        heights[road_dist > hw] += np.float32(p.curb_height_m)  # sidewalks and lots are raised
        self.heightfield = Heightfield(np.array([xmin, ymin]), res, heights)
        self.terrain_shape = shape
        self.bounds = (float(xmin), float(ymin), float(xs[-1]), float(ys[-1]))
        self.road_dist = road_dist
        self.grid_axes = (xs, ys)

    # ---- static structures ------------------------------------------------------------

    def _init_occupancy(self):
        """Coarse (0.5 m) grid of cells already taken: roads, sidewalks, placed structures."""
        res = 0.5
        xmin, ymin, xmax, ymax = self.bounds
        nx = int((xmax - xmin) / res)
        ny = int((ymax - ymin) / res)
        fine_res = self.p.heightfield_resolution_m
        ci = np.clip(((xmin + res * (np.arange(nx) + 0.5)) - xmin) / fine_res, 0, self.road_dist.shape[0] - 1)
        cj = np.clip(((ymin + res * (np.arange(ny) + 0.5)) - ymin) / fine_res, 0, self.road_dist.shape[1] - 1)
        sampled = self.road_dist[np.round(ci).astype(int)[:, None], np.round(cj).astype(int)[None, :]]
        limit = self.p.half_road_width_m + self.p.sidewalk_width_m - 0.3
        self.occupied = sampled < limit
        self.occ_res = res
        self.occ_origin = np.array([xmin, ymin])
        del self.road_dist

    def _footprint_cells(self, centre, yaw, length, width):
        step = 0.35
        u = np.arange(-length / 2 + 0.05, length / 2, step)
        v = np.arange(-width / 2 + 0.05, width / 2, step)
        if len(u) == 0:
            u = np.array([0.0])
        if len(v) == 0:
            v = np.array([0.0])
        uu, vv = np.meshgrid(np.append(u, length / 2 - 0.05), np.append(v, width / 2 - 0.05), indexing="ij")
        c, s = math.cos(yaw), math.sin(yaw)
        x = centre[0] + c * uu - s * vv
        y = centre[1] + s * uu + c * vv
        i = np.floor((x - self.occ_origin[0]) / self.occ_res).astype(int).ravel()
        j = np.floor((y - self.occ_origin[1]) / self.occ_res).astype(int).ravel()
        return i, j

    def _try_occupy(self, centre, yaw, length, width) -> bool:
        i, j = self._footprint_cells(centre, yaw, length, width)
        nx, ny = self.occupied.shape
        if i.min() < 0 or j.min() < 0 or i.max() >= nx or j.max() >= ny:
            return False
        if self.occupied[i, j].any():
            return False
        self.occupied[i, j] = True
        return True

    def _terrain_z(self, x: float, y: float) -> float:
        return float(self.heightfield.height_at(np.array([x]), np.array([y]))[0])

    def _new_static(self, kind: str, centre, size, yaw) -> int:
        self.static_objects.append(
            SceneObject(
                kind=kind,
                class_id=int(ObjectClass.UNKNOWN),
                track_id=-1,
                center=np.asarray(centre, dtype=np.float64),
                size=np.asarray(size, dtype=np.float64),
                heading=float(yaw),
                velocity=np.zeros(3),
                labelled=False,
            )
        )
        return len(self.static_objects) - 1

    def _box(self, kind, xy, yaw, length, width, height, z_bottom=None, obj=None):
        """Add an oriented box standing on the terrain (or from ``z_bottom``)."""
        if z_bottom is None:
            # Stand on the lowest corner (sunk a little) so sloped ground never shows a gap.
            c, s = math.cos(yaw), math.sin(yaw)
            du = np.array([1, 1, -1, -1]) * 0.5 * length
            dv = np.array([1, -1, 1, -1]) * 0.5 * width
            corner_z = self.heightfield.height_at(xy[0] + c * du - s * dv, xy[1] + s * du + c * dv)
            top = self._terrain_z(xy[0], xy[1]) + height
            z_bottom = float(np.min(corner_z)) - 0.15
            height = top - z_bottom
        centre = np.array([xy[0], xy[1], z_bottom + height / 2])
        if obj is None:
            obj = self._new_static(kind, centre, (length, width, height), yaw)
        self.boxes.append((centre, (length, width, height), yaw, obj))
        return obj

    def _tree(self, xy, crown_scale=1.0):
        rng = self.rng
        z = self._terrain_z(xy[0], xy[1])
        crown = float(rng.uniform(1.3, 2.4)) * crown_scale
        trunk_top = 2.4 + 0.5 * crown + float(rng.uniform(0.0, 1.0))
        radius = float(rng.uniform(0.12, 0.18))
        crown_centre = np.array([xy[0], xy[1], z + trunk_top + 0.5 * crown])
        obj = self._new_static(
            "tree",
            np.array([xy[0], xy[1], z + 0.5 * (trunk_top + 1.5 * crown)]),
            (2 * crown, 2 * crown, trunk_top + 1.5 * crown),
            0.0,
        )
        self.cylinders.append((np.array(xy, dtype=float), radius, (z - 0.2, z + trunk_top + 0.3), obj))
        self.spheres.append((crown_centre, crown, obj))

    def _street_light(self, xy, toward_road: np.ndarray):
        z = self._terrain_z(xy[0], xy[1])
        height = float(self.rng.uniform(6.5, 8.0))
        yaw = math.atan2(toward_road[1], toward_road[0])
        obj = self._new_static("street_light", np.array([xy[0], xy[1], z + height / 2]), (0.2, 0.2, height), yaw)
        self.cylinders.append((np.array(xy, dtype=float), 0.1, (z - 0.2, z + height), obj))
        arm_centre = np.asarray(xy) + 0.9 * toward_road
        self._box(None, arm_centre, yaw, 1.9, 0.25, 0.18, z_bottom=z + height - 0.25, obj=obj)

    def _stop_sign(self, xy, facing: np.ndarray):
        z = self._terrain_z(xy[0], xy[1])
        yaw = math.atan2(facing[1], facing[0])
        obj = self._new_static("stop_sign", np.array([xy[0], xy[1], z + 1.4]), (0.75, 0.75, 2.8), yaw)
        self.cylinders.append((np.array(xy, dtype=float), 0.04, (z - 0.2, z + 2.2), obj))
        self._box(None, xy, yaw, 0.05, 0.75, 0.75, z_bottom=z + 2.05, obj=obj)

    def _traffic_light(self, xy, facing: np.ndarray, over_road: np.ndarray, reach_m: float):
        z = self._terrain_z(xy[0], xy[1])
        yaw = math.atan2(facing[1], facing[0])
        height = 5.6
        obj = self._new_static("traffic_light", np.array([xy[0], xy[1], z + height / 2]), (0.3, 0.3, height), yaw)
        self.cylinders.append((np.array(xy, dtype=float), 0.13, (z - 0.2, z + height), obj))
        mast_yaw = math.atan2(over_road[1], over_road[0])
        mast_centre = np.asarray(xy) + 0.5 * reach_m * over_road
        self._box(None, mast_centre, mast_yaw, reach_m, 0.2, 0.2, z_bottom=z + height - 0.3, obj=obj)
        head = np.asarray(xy) + (reach_m - 0.4) * over_road
        self._box(None, head, yaw, 0.35, 0.35, 1.0, z_bottom=z + height - 1.35, obj=obj)
        self._box(None, xy, yaw, 0.3, 0.3, 0.9, z_bottom=z + 2.2, obj=obj)

    def _frontage(self, origin, along, outward, length):
        """Fill one road side's building line (from ``origin`` along ``along``) with lots."""
        rng = self.rng
        yaw = math.atan2(along[1], along[0])
        pos = float(rng.uniform(0.0, 3.0))
        while pos < length - 4.0:
            r = rng.random()
            width = float(rng.uniform(7.0, 20.0))
            width = min(width, length - pos)
            if width < 4.0:
                break
            front = origin + (pos + width / 2) * along
            if r < 0.7:
                depth = float(rng.uniform(8.0, 18.0))
                h = rng.random()
                height = float(rng.uniform(4.0, 9.0) if h < 0.5 else rng.uniform(9.0, 16.0) if h < 0.85 else rng.uniform(16.0, 30.0))
                setback = 0.0 if rng.random() < 0.8 else float(rng.uniform(2.5, 5.0))
                placed = False
                for d in (depth, depth * 0.6):
                    centre = front + (setback + d / 2) * outward
                    if self._try_occupy(centre, yaw, width, d):
                        self._box("building", centre, yaw, width, d, height)
                        placed = True
                        break
                if not placed:
                    pos += 3.0  # blocked (usually by a corner building): slide along and retry
                    continue
                if setback > 0:
                    hedge_c = front + 0.6 * outward
                    if self._try_occupy(hedge_c, yaw, width * 0.9, 0.9):
                        self._box("hedge", hedge_c, yaw, width * 0.9, 0.9, float(rng.uniform(0.8, 1.4)))
            elif r < 0.8:
                centre = front + 0.2 * outward
                if self._try_occupy(centre, yaw, width, 0.3):
                    self._box("wall", centre, yaw, width, 0.3, float(rng.uniform(1.4, 2.6)))
                    tree_xy = front + float(rng.uniform(3.0, 6.0)) * outward
                    if rng.random() < 0.6 and self._try_occupy(tree_xy, 0.0, 0.8, 0.8):
                        self._tree(tree_xy)
            elif r < 0.91:
                hedge_w = float(rng.uniform(0.7, 1.2))
                centre = front + (0.2 + hedge_w / 2) * outward
                if self._try_occupy(centre, yaw, width, hedge_w):
                    self._box("hedge", centre, yaw, width, hedge_w, float(rng.uniform(0.7, 1.5)))
            else:
                tree_xy = front + float(rng.uniform(2.0, 5.0)) * outward
                if self._try_occupy(tree_xy, 0.0, 0.8, 0.8):
                    self._tree(tree_xy)
            pos += width
            if rng.random() < 0.55:
                gap = float(rng.uniform(2.5, 8.0))
                spot = origin + (pos + gap / 2) * along + 1.2 * outward
                if gap >= 3.0 and self._try_occupy(spot, yaw, 1.0, 1.0):
                    self.standing.append((spot[0], spot[1], yaw + math.pi / 2 * (1 if rng.random() < 0.5 else -1)))
                pos += gap

    def _build_static(self):
        p = self.p
        rng = self.rng
        self.static_objects: list[SceneObject] = []
        self.boxes = []
        self.cylinders = []
        self.spheres = []
        self.standing = []
        self.furniture = []
        self._init_occupancy()
        hw = p.half_road_width_m
        building_line = hw + p.sidewalk_width_m
        corner_clear = hw + p.sidewalk_width_m + 2.0

        for road in self.roads:
            line = road.centreline
            ends_at_junction = road.end_junction >= 0
            for side in (+1, -1):
                # Straight pieces of this side, away from junction corners.
                q = line.points
                s = line.s
                for i in range(len(q) - 1):
                    piece_len = s[i + 1] - s[i]
                    if piece_len < 10.0:
                        continue
                    a0 = s[i] + (building_line if i == 0 else 0.0)
                    a1 = s[i + 1] - (building_line if (i == len(q) - 2 and ends_at_junction) else 0.0)
                    if i == len(q) - 2 and not ends_at_junction:
                        a1 = s[i + 1] - p.dead_end_disc_radius_m - p.sidewalk_width_m
                    if a1 - a0 < 6.0:
                        continue
                    d = line.directions[i]
                    normal = _rot90(d) * side
                    origin = q[i] + (a0 - s[i]) * d + building_line * normal
                    if side > 0:
                        self._frontage(origin, d, normal, a1 - a0)
                    else:
                        # Walk the right side in the opposite direction so "outward" is left of travel.
                        end = q[i] + (a1 - s[i]) * d + building_line * normal
                        self._frontage(end, -d, normal, a1 - a0)

                # Street furniture on the curb side of the sidewalk.
                lights = rng.random() < 0.7 and (side > 0) == (road.index % 2 == 0)
                trees = rng.random() < 0.55
                if not (lights or trees):
                    continue
                far_clear = corner_clear if ends_at_junction else p.dead_end_disc_radius_m + 2.0
                usable = line.length - corner_clear - far_clear
                if usable < 5.0:
                    continue
                side_line = line.offset(side * p.furniture_offset_m)
                scale = side_line.length / line.length
                if lights:
                    a = corner_clear + float(rng.uniform(2, 10))
                    while a < line.length - far_clear:
                        xy = side_line.points_at(np.array([a * scale]))[0]
                        tangent = side_line.tangents_at(np.array([a * scale]))[0]
                        self._street_light(xy, -side * _rot90(tangent))
                        self.furniture.append(xy)
                        a += float(rng.uniform(26, 36))
                if trees:
                    a = corner_clear + float(rng.uniform(2, 8))
                    while a < line.length - far_clear:
                        xy = side_line.points_at(np.array([a * scale]))[0]
                        if all(np.linalg.norm(xy - f) > 2.5 for f in self.furniture[-40:]):
                            self._tree(xy)
                            self.furniture.append(xy)
                        a += float(rng.uniform(9, 15))

        # Signs and traffic lights at the junction approaches (right side of incoming traffic).
        for junction in self.junctions:
            for arm in junction.arms:
                u = arm.direction
                left = _rot90(u)
                xy = junction.position + (p.stop_setback_m + 0.5) * u + p.furniture_offset_m * left
                if junction.control == CONTROL_SIGNAL:
                    reach = hw - 0.5 * p.lane_width_m + 0.3
                    self._traffic_light(xy, u, -left, reach)
                    self.furniture.append(xy)
                elif arm.stop_sign:
                    self._stop_sign(xy, u)
                    self.furniture.append(xy)

        self.static_primitives = self._primitives()

    def _primitives(self) -> Primitives:
        def arr(items, k, shape, dtype=np.float64):
            if not items:
                return np.zeros(shape, dtype)
            return np.array([it[k] for it in items], dtype=dtype)

        boxes, cyls, sphs = self.boxes, self.cylinders, self.spheres
        return Primitives(
            box_center=arr(boxes, 0, (0, 3)),
            box_size=arr(boxes, 1, (0, 3)),
            box_yaw=arr(boxes, 2, (0,)),
            box_object=arr(boxes, 3, (0,), np.int32),
            cyl_center_xy=arr(cyls, 0, (0, 2)),
            cyl_radius=arr(cyls, 1, (0,)),
            cyl_z=arr(cyls, 2, (0, 2)),
            cyl_object=arr(cyls, 3, (0,), np.int32),
            sph_center=arr(sphs, 0, (0, 3)),
            sph_radius=arr(sphs, 1, (0,)),
            sph_object=arr(sphs, 2, (0,), np.int32),
        )

    # ---- assembly ---------------------------------------------------------------------

    def build(self, seed: int) -> Town:
        self._build_roads()
        self._build_lanes()
        self._build_junctions()
        self._build_sidewalks()
        self._terrain()
        self._build_static()
        node_edges: list[list[tuple[int, int]]] = [[] for _ in self.ped_nodes]
        for edge in self.ped_edges:
            node_edges[edge.start_node].append((edge.index, +1))
            node_edges[edge.end_node].append((edge.index, -1))
        standing = np.array(self.standing, dtype=np.float64).reshape(-1, 3)
        return Town(
            params=self.p,
            seed=seed,
            heightfield=self.heightfield,
            terrain_shape=self.terrain_shape,
            bounds=self.bounds,
            roads=self.roads,
            segments=self.segments,
            junctions=self.junctions,
            crosswalks=self.crosswalks,
            ped_node_xy=np.array(self.ped_nodes),
            ped_edges=self.ped_edges,
            ped_node_edges=node_edges,
            standing_spots=standing,
            static_primitives=self.static_primitives,
            static_objects=self.static_objects,
            furniture_xy=np.array(self.furniture, dtype=np.float64).reshape(-1, 2),
        )
