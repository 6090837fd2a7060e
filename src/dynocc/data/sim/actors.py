"""Dynamic agents of the simulated town: vehicles, cyclists, pedestrians and the ego.

World frame (x east, y north, z up), metres, seconds, radians.

Lane agents (moving vehicles, cyclists and the ego) share one traffic model:

* Longitudinal: the Intelligent Driver Model (IDM) against the nearest agent ahead along
  the agent's planned route (including the ego), against the stop line when the agent may
  not enter the junction, and against curve speed limits ahead.
* Lateral: a kinematic bicycle model about the rear axle; the front wheel angle comes from
  pure pursuit of a point ahead on the lane centreline (cyclists keep 0.9 m right of it;
  vehicles pulling out of a parking spot follow a lateral offset that decays to zero).
* Junctions: traffic signals (two phases with yellow and all-red), all-way stops
  (first come, first served after a full stop) and priority junctions (the minor arm stops
  and yields). Turning movements yield to conflicting movements of higher rank (gap
  acceptance). An agent *commits* to a junction when it is allowed in and can no longer
  stop comfortably; no two committed agents have conflicting movements, an agent only
  commits if its exit lane has room (no gridlock) and if no pedestrian is on the
  crosswalks it drives over.

Parked vehicles stand in the parking strips (labelled, speed 0) and pull out into traffic
at random times when there is a gap; for every pull-out some moving car later slows down
and parks in a free spot ahead, so the mix stays balanced over long runs. Pedestrians walk the sidewalk network on the right
half of the walkway, cross at crosswalks when signals and vehicles allow, pause now and
then, and a share of them stand still in driveways. A pedestrian never steps into another
pedestrian's or a vehicle's box.

Agent reference point: vehicles and cyclists carry the position of the *rear axle centre*
(``x, y``), the box centre lies ``length/2 - rear_overhang`` ahead of it along the heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dynocc.data.frame import ObjectClass
from dynocc.data.sim.town import (
    CONTROL_ALL_STOP,
    CONTROL_SIGNAL,
    SIGNAL_GREEN,
    SIGNAL_YELLOW,
    TURN_LEFT,
    TURN_RIGHT,
    TURN_STRAIGHT,
    Town,
)

MAX_BRAKE_MPS2 = 7.0
HARD_SPEED_LIMIT_MPS = 15.0
ROUTE_HORIZON_M = 110.0
LEADER_HORIZON_M = 90.0
STOP_HORIZON_M = 90.0
GAP_ACCEPTANCE_S = 6.5
CYCLIST_OFFSET_M = 0.9
PULL_OUT_LENGTH_M = 11.0
PARK_RAMP_M = 12.0
TRACKING_POINT = 0.75  # fraction of the wheelbase ahead of the rear axle kept on the lane
PED_LATERAL_RANGE_M = (0.4, 0.85)

# Ego vehicle: footprint x in [-0.8, 4.371], y in [-1, 1] in its own frame.
EGO_REAR_OVERHANG_M = 0.8
EGO_LENGTH_M = 4.371 + 0.8
EGO_WIDTH_M = 2.0
EGO_HEIGHT_M = 1.78
EGO_WHEELBASE_M = 3.0
EGO_TRACK_M = 1.7


@dataclass(frozen=True)
class VehicleType:
    """Size ranges (metres) and dynamics of one kind of vehicle.

    ``rear_overhang`` and ``wheelbase`` are fractions of the length.
    """

    name: str
    class_id: int
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]
    rear_overhang: float
    wheelbase: float
    accel: tuple[float, float]
    desired_speed: tuple[float, float]
    max_steer: float


VEHICLE_TYPES = {
    "car": VehicleType("car", ObjectClass.VEHICLE, (4.1, 4.9), (1.75, 1.95), (1.40, 1.70), 0.19, 0.60, (1.4, 2.0), (10.5, 14.0), 0.65),
    "van": VehicleType("van", ObjectClass.VEHICLE, (5.5, 6.5), (2.0, 2.2), (2.2, 2.7), 0.20, 0.58, (1.1, 1.5), (10.0, 13.0), 0.65),
    "truck": VehicleType("truck", ObjectClass.VEHICLE, (7.0, 10.0), (2.4, 2.55), (3.0, 3.5), 0.21, 0.55, (0.8, 1.1), (9.0, 11.5), 0.75),
    "bus": VehicleType("bus", ObjectClass.VEHICLE, (10.5, 12.0), (2.5, 2.6), (3.0, 3.3), 0.23, 0.54, (0.8, 1.0), (9.0, 11.0), 0.75),
    "cyclist": VehicleType("cyclist", ObjectClass.CYCLIST, (1.7, 1.9), (0.6, 0.7), (1.65, 1.85), 0.19, 0.58, (0.8, 1.2), (4.0, 6.5), 0.7),
}
MOVING_MIX = (("car", 0.74), ("van", 0.12), ("truck", 0.08), ("bus", 0.06))
PARKED_MIX = (("car", 0.86), ("van", 0.14))

PED_WALKING, PED_WAITING, PED_CROSSING, PED_PAUSED, PED_STANDING = range(5)


def _pick(rng: np.random.Generator, mix) -> str:
    names = [m[0] for m in mix]
    weights = np.array([m[1] for m in mix])
    return names[int(rng.choice(len(names), p=weights / weights.sum()))]


def box_penetration(center: np.ndarray, yaw: float, half: np.ndarray,
                    centers: np.ndarray, yaws: np.ndarray, halves: np.ndarray) -> np.ndarray:
    """Overlap depth (metres, > 0 means overlapping) of one 2D oriented box against many.

    ``center (2,)``, ``half (2,)`` half length/width; ``centers (N, 2)``, ``yaws (N,)``,
    ``halves (N, 2)``. The depth is the smallest projection overlap over the four
    separating axes (negative: the boxes are apart by at least that much on some axis).
    """
    if len(centers) == 0:
        return np.zeros(0)
    a_axes = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])  # (2, 2)
    b_axes = np.stack(
        [np.stack([np.cos(yaws), np.sin(yaws)], -1), np.stack([-np.sin(yaws), np.cos(yaws)], -1)], axis=1
    )  # (N, 2, 2)
    delta = centers - center  # (N, 2)
    depth = np.full(len(centers), np.inf)
    for k in range(2):
        axis = a_axes[k]
        ra = half[k]
        rb = np.abs(b_axes[:, 0] @ axis) * halves[:, 0] + np.abs(b_axes[:, 1] @ axis) * halves[:, 1]
        depth = np.minimum(depth, ra + rb - np.abs(delta @ axis))
    for k in range(2):
        axes = b_axes[:, k]  # (N, 2)
        rb = halves[:, k]
        ra = np.abs(axes @ a_axes[0]) * half[0] + np.abs(axes @ a_axes[1]) * half[1]
        depth = np.minimum(depth, ra + rb - np.abs(np.sum(delta * axes, axis=1)))
    return depth


# --------------------------------------------------------------------------------------
# Lane agents
# --------------------------------------------------------------------------------------


class LaneAgent:
    """A vehicle, cyclist or the ego driving along the lane graph.

    State: rear-axle position ``x, y`` (m), ``yaw`` (rad), speed ``v`` (m/s, >= 0), front
    wheel angle ``steer`` (rad), ``yaw_rate`` (rad/s); ``route`` (lane segment indices,
    ``route[0]`` the current one, planned ``ROUTE_HORIZON_M`` ahead) and ``s``, the rear
    axle's arc length along ``route[0]``; ``lateral`` (m, right of the centreline; cyclists).
    Per step: ``ns_junction / ns_connector / ns_dist`` (next stop line: junction, the
    movement through it, front-to-line distance in m), ``control_ok`` (signal or sign lets
    it go), ``queue_head`` (first in its queue), ``leader*`` (nearest agent ahead).
    ``holds``: junction reservations ``[junction, connector, entered]``; ``merge_*``: the
    pull-out from a parking spot; ``park_lane / park_s``: a parking manoeuvre in progress.
    """

    __slots__ = (
        "track_id", "kind", "class_id", "is_ego", "length", "width", "height", "rear_overhang",
        "wheelbase", "max_steer", "a_max", "b_comf", "headway_s", "min_gap_m", "desired_speed",
        "x", "y", "yaw", "v", "steer", "yaw_rate", "accel", "route", "s", "prev_seg", "lateral",
        "merge_offset", "merge_u", "holds", "stop_since", "stop_junction", "rng",
        "ns_junction", "ns_connector", "ns_dist", "control_ok", "front_ext", "route_ahead",
        "stopped_time", "leader", "leader_gap", "leader_v", "queue_head",
        "park_lane", "park_s",
    )

    def __init__(self, track_id: int, kind: str, rng: np.random.Generator):
        self.track_id = track_id
        self.kind = kind
        self.is_ego = kind == "ego"
        self.rng = rng
        self.x = self.y = self.yaw = self.v = self.steer = self.yaw_rate = self.accel = 0.0
        self.route: list[int] = []
        self.s = 0.0
        self.prev_seg = -1
        self.lateral = 0.0
        self.merge_offset = 0.0
        self.merge_u = 0.0
        self.holds: list[list] = []  # [junction, connector, entered]
        self.stop_since = -1.0
        self.stop_junction = -1
        self.ns_junction = -1
        self.ns_connector = -1
        self.ns_dist = math.inf
        self.control_ok = False
        self.route_ahead = 0.0
        self.stopped_time = 0.0
        self.leader = None
        self.leader_gap = math.inf
        self.leader_v = 0.0
        self.queue_head = False
        self.park_lane = -1  # parking manoeuvre: curb lane and rear-axle arc length of the spot
        self.park_s = 0.0

    def set_dims(self, length, width, height, rear_overhang, wheelbase):
        self.length = float(length)
        self.width = float(width)
        self.height = float(height)
        self.rear_overhang = float(rear_overhang)
        self.wheelbase = float(wheelbase)
        self.front_ext = self.length - self.rear_overhang

    def box_center_xy(self) -> tuple[float, float]:
        c = 0.5 * self.length - self.rear_overhang
        return self.x + c * math.cos(self.yaw), self.y + c * math.sin(self.yaw)


@dataclass
class ParkedVehicle:
    """A vehicle standing in a parking strip: ``lane`` (curb lane segment), ``s_center``
    (box centre arc length along it), rear-axle pose ``x, y, yaw`` and its size."""

    track_id: int
    kind: str
    lane: int
    s_center: float
    x: float
    y: float
    yaw: float
    length: float
    width: float
    height: float
    rear_overhang: float
    wheelbase: float


def _sample_vehicle_dims(rng: np.random.Generator, kind: str):
    vt = VEHICLE_TYPES[kind]
    length = rng.uniform(*vt.length)
    width = rng.uniform(*vt.width)
    height = rng.uniform(*vt.height)
    return length, width, height, vt.rear_overhang * length, vt.wheelbase * length


class Traffic:
    """All lane agents (the ego is ``agents[0]``, track id 0) and the parked vehicles.

    ``commits[j]`` maps the track id of every agent allowed into junction ``j`` to
    ``(agent, connector)`` until its rear has left the junction. Each pull-out schedules a
    parking manoeuvre of some moving car so the numbers of parked and moving vehicles stay
    balanced over long runs.
    """

    def __init__(self, town: Town, config, rng: np.random.Generator, ego_rng: np.random.Generator,
                 next_track_id: int = 1):
        self.town = town
        self.segments = town.segments
        self.junctions = town.junctions
        self.rng = rng
        self.config = config
        self.time_s = 0.0
        self.agents: list[LaneAgent] = []
        self.parked: list[ParkedVehicle] = []
        self.commits: list[dict[int, tuple[LaneAgent, int]]] = [dict() for _ in town.junctions]
        self.reserved_crosswalks: set[int] = set()
        self.imminent_crosswalks: set[int] = set()
        self._next_track_id = next_track_id
        self._siblings = {}
        for seg in self.segments:
            if seg.kind == "connector":
                self._siblings.setdefault(seg.entry_lane, []).append(seg.index)
        self._pending_parkings = 0
        self._feeders: dict[int, list[int]] = {}
        for seg in self.segments:
            for nxt in seg.successors:
                self._feeders.setdefault(nxt, []).append(seg.index)
        self._place_parked(config.num_parked_vehicles)
        self._place_moving(config, ego_rng)

    # ---- construction -----------------------------------------------------------------

    def _new_id(self) -> int:
        tid = self._next_track_id
        self._next_track_id += 1
        return tid

    def _place_parked(self, count: int):
        rng = self.rng
        spots = []
        for seg in self.segments:
            for a, b in seg.parking:
                pos = a + float(rng.uniform(0.0, 3.0))
                while True:
                    kind = _pick(rng, PARKED_MIX)
                    dims = _sample_vehicle_dims(rng, kind)
                    if pos + dims[0] > b:
                        break
                    spots.append((seg.index, pos + dims[0] / 2, kind, dims))
                    pos += dims[0] + float(rng.uniform(1.2, 6.0))
        if count > len(spots):
            raise ValueError(f"WorldConfig.num_parked_vehicles={count} exceeds the {len(spots)} parking spots")
        chosen = sorted(rng.choice(len(spots), size=count, replace=False).tolist())
        offset = self.town.params.parking_offset_m
        for k in chosen:
            lane, s_center, kind, (length, width, height, ro, wb) = spots[k]
            line = self.segments[lane].centreline
            px, py, dx, dy = line.pose_at(s_center)
            yaw = math.atan2(dy, dx)
            back = 0.5 * length - ro
            x = px + offset * dy - back * dx
            y = py - offset * dx - back * dy
            self.parked.append(
                ParkedVehicle(self._new_id(), kind, lane, s_center, x, y, yaw, length, width, height, ro, wb)
            )

    def _init_agent(self, agent: LaneAgent, dims, vt: VehicleType | None):
        rng = self.rng
        agent.set_dims(*dims)
        if vt is not None:
            agent.class_id = int(vt.class_id)
            agent.max_steer = vt.max_steer
            agent.a_max = float(rng.uniform(*vt.accel))
            agent.desired_speed = float(min(rng.uniform(*vt.desired_speed), HARD_SPEED_LIMIT_MPS))
        agent.b_comf = 2.5 if agent.kind != "cyclist" else 2.0
        agent.headway_s = float(rng.uniform(1.1, 1.6))
        agent.min_gap_m = 2.0 if agent.kind != "cyclist" else 1.5

    def _place_moving(self, config, ego_rng):
        rng = self.rng
        lanes = [s for s in self.segments if s.kind == "lane" and s.length > 25.0]
        taken: dict[int, list[tuple[float, float]]] = {}

        def try_place(agent: LaneAgent, tries: int = 400) -> bool:
            for _ in range(tries):
                seg = lanes[int(rng.integers(len(lanes)))]
                lo = agent.rear_overhang + 2.0
                hi = seg.length - agent.front_ext - 16.0
                if hi <= lo:
                    continue
                s = float(rng.uniform(lo, hi))
                body = (s - agent.rear_overhang - 4.0, s + agent.front_ext + 4.0)
                if any(body[0] < b and a < body[1] for a, b in taken.get(seg.index, [])):
                    continue
                taken.setdefault(seg.index, []).append(body)
                agent.route = [seg.index]
                agent.s = s
                px, py, dx, dy = seg.centreline.pose_at(s)
                agent.x = px + agent.lateral * dy
                agent.y = py - agent.lateral * dx
                agent.yaw = math.atan2(dy, dx)
                self._extend_route(agent)
                return True
            return False

        ego = LaneAgent(0, "ego", ego_rng)
        ego.set_dims(EGO_LENGTH_M, EGO_WIDTH_M, EGO_HEIGHT_M, EGO_REAR_OVERHANG_M, EGO_WHEELBASE_M)
        ego.class_id = int(ObjectClass.VEHICLE)
        ego.max_steer = 0.6
        ego.a_max = 1.8
        ego.b_comf = 2.5
        ego.headway_s = 1.4
        ego.min_gap_m = 2.5
        ego.desired_speed = float(config.ego_max_speed_mps)
        if not try_place(ego, 2000):
            raise ValueError("could not place the ego vehicle")
        self.agents.append(ego)
        specs = [_pick(rng, MOVING_MIX) for _ in range(config.num_moving_vehicles)]
        specs += ["cyclist"] * config.num_cyclists
        for kind in specs:
            agent = LaneAgent(self._new_id(), kind, rng)
            if kind == "cyclist":
                agent.lateral = CYCLIST_OFFSET_M
            self._init_agent(agent, _sample_vehicle_dims(rng, kind), VEHICLE_TYPES[kind])
            if not try_place(agent):
                field_name = "num_cyclists" if kind == "cyclist" else "num_moving_vehicles"
                value = getattr(config, field_name)
                raise ValueError(f"WorldConfig.{field_name}={value} does not fit on the town's lanes")
            agent.v = float(rng.uniform(0.0, 0.6)) * min(agent.desired_speed, 8.0)
            self.agents.append(agent)

    # ---- routes -----------------------------------------------------------------------

    def _choose_successor(self, agent: LaneAgent, seg_id: int) -> int:
        options = self.segments[seg_id].successors
        if len(options) == 1:
            return options[0]
        weights = []
        big = agent.length > 7.0
        for o in options:
            seg = self.segments[o]
            w = {TURN_STRAIGHT: 0.5, TURN_LEFT: 0.25, TURN_RIGHT: 0.25}.get(seg.turn, 0.3)
            if big and seg.turn == TURN_RIGHT:
                w = 0.0  # a long vehicle's front would sweep over the next stop line
            if seg.kind == "connector" and self.segments[seg.exit_lane].leads_to_dead_end:
                w *= 0.0 if big else 0.4
            weights.append(w)
        weights = np.array(weights)
        if weights.sum() <= 0:
            weights = np.ones(len(options))
        return options[int(agent.rng.choice(len(options), p=weights / weights.sum()))]

    def _extend_route(self, agent: LaneAgent):
        """Plan at least ``ROUTE_HORIZON_M`` ahead and one segment past the next junction."""
        segs = self.segments
        ahead = sum(segs[r].length for r in agent.route) - agent.s
        while ahead < ROUTE_HORIZON_M or segs[agent.route[-1]].end_junction >= 0:
            nxt = self._choose_successor(agent, agent.route[-1])
            agent.route.append(nxt)
            ahead += segs[nxt].length
        agent.route_ahead = ahead

    def _route_locate(self, agent: LaneAgent, s: float):
        """``(polyline, local_s)`` of route position ``s`` (relative to ``route[0]``'s start)."""
        segs = self.segments
        route = agent.route
        last = len(route) - 1
        for k, seg_id in enumerate(route):
            line = segs[seg_id].centreline
            if s <= line.length or k == last:
                return line, s
            s -= line.length
        raise RuntimeError("empty route")

    def _route_pose(self, agent: LaneAgent, s: float) -> tuple[float, float, float, float]:
        line, s_local = self._route_locate(agent, s)
        return line.pose_at(s_local)

    # ---- per-step helpers -------------------------------------------------------------

    def _next_stop(self, agent: LaneAgent):
        """The next stop line on the route: junction, connector and front-to-line distance."""
        segs = self.segments
        cum = -agent.s
        route = agent.route
        for k in range(len(route) - 1):
            seg = segs[route[k]]
            if seg.kind == "lane" and seg.end_junction >= 0:
                d = cum + seg.length - agent.front_ext
                if d > STOP_HORIZON_M:
                    break
                j = seg.end_junction
                c = route[k + 1]
                if any(h[0] == j and h[1] == c for h in agent.holds):
                    cum += seg.length
                    continue
                return j, c, d
            cum += seg.length
            if cum > STOP_HORIZON_M:
                break
        return -1, -1, math.inf

    def _control_ok(self, agent: LaneAgent) -> bool:
        j = agent.ns_junction
        if j < 0:
            return False
        junction = self.junctions[j]
        conn = self.segments[agent.ns_connector]
        arm = junction.arms[conn.entry_arm]
        if junction.control == CONTROL_SIGNAL:
            state, _ = junction.signal_state(arm.phase, self.time_s)
            if state == SIGNAL_GREEN:
                return True
            if state == SIGNAL_YELLOW:
                if conn.turn == TURN_LEFT and agent.ns_dist < 2.5 and agent.v < 1.0:
                    return True  # a left-turner waiting at the line goes when oncoming traffic stops
                return agent.ns_dist < agent.v * agent.v / (2 * 3.0)
            return False
        if arm.stop_sign:
            return agent.stop_junction == j and agent.stop_since >= 0 and self.time_s - agent.stop_since >= 1.0
        return True

    def _register(self):
        occ: dict[int, list] = {}
        primary: dict[int, list] = {}
        segs = self.segments
        for a in self.agents:
            seg_id = a.route[0]
            occ.setdefault(seg_id, []).append((a.s, a))
            primary.setdefault(seg_id, []).append(a)
            rear = a.s - a.rear_overhang
            if rear < 7.0 and a.prev_seg >= 0:
                occ.setdefault(a.prev_seg, []).append((a.s + segs[a.prev_seg].length, a))
                seg = segs[seg_id]
                if seg.kind == "connector":
                    for sib in self._siblings.get(seg.entry_lane, ()):
                        if sib != seg_id:
                            occ.setdefault(sib, []).append((a.s, a))
        self._occ = occ
        self._primary = primary

    def _leader(self, agent: LaneAgent):
        """``(gap_m, leader_speed, leader)`` of the nearest agent ahead on the route."""
        segs = self.segments
        occ = self._occ
        front = agent.s + agent.front_ext
        best_gap = math.inf
        best_v = 0.0
        best = None
        cum = 0.0
        for seg_id in agent.route:
            if cum - front > LEADER_HORIZON_M:
                break
            for s_other, other in occ.get(seg_id, ()):
                if other is agent:
                    continue
                pos = cum + s_other
                if pos <= agent.s:
                    continue
                gap = pos - other.rear_overhang - front
                if gap < best_gap:
                    best_gap, best_v, best = gap, other.v, other
            cum += segs[seg_id].length
        return best_gap, best_v, best

    def _exit_space(self, exit_lane: int, junction: int, me: LaneAgent) -> float:
        seg = self.segments[exit_lane]
        free = seg.length
        for a in self._primary.get(exit_lane, ()):
            if a is not me:
                free = min(free, a.s - a.rear_overhang)
        for other, conn in self.commits[junction].values():
            if other is not me and self.segments[conn].exit_lane == exit_lane and other.route[0] != exit_lane:
                free -= other.length + 2.5
        return free

    def _may_enter(self, agent: LaneAgent, ped_crossing: set[int]) -> bool:
        """Whether ``agent`` may pass its next stop line now (see the module docstring)."""
        if not agent.control_ok:
            return False
        j = agent.ns_junction
        junction = self.junctions[j]
        conn = self.segments[agent.ns_connector]
        m = conn.movement
        if not agent.queue_head:
            return False
        if junction.control == CONTROL_ALL_STOP:
            for other in self._approaching[j]:
                if other is agent or other.stop_junction != j or other.stop_since < 0:
                    continue
                om = self.segments[other.ns_connector].movement
                if other.stop_since < agent.stop_since and junction.conflicts[m, om]:
                    return False
        big = agent.length > 7.0
        for other, oconn in self.commits[j].values():
            if other is agent:
                continue
            om = self.segments[oconn].movement
            wide = big or other.length > 7.0
            if not (junction.big_conflicts if wide else junction.conflicts)[m, om]:
                continue
            # Committed vehicles block until their rear has passed the conflict zone.
            clear_s = (junction.big_conflict_clear_s if wide else junction.conflict_clear_s)[om, m]
            if other.route[0] == oconn:
                rear = other.s - other.rear_overhang
            elif any(h[0] == j and h[2] for h in other.holds):
                rear = self.segments[oconn].length + other.s - other.rear_overhang
            else:
                rear = -math.inf
            if rear < clear_s + 0.5:
                return False
        for other in self._approaching[j]:
            # Only the first vehicle of each queue can take the right of way.
            if other is agent or not other.control_ok or not other.queue_head:
                continue
            oseg = self.segments[other.ns_connector]
            if oseg.rank <= conn.rank or not junction.conflicts[m, oseg.movement]:
                continue
            if other.ns_dist / max(other.v, 1.5) < GAP_ACCEPTANCE_S:
                return False
        for cw in conn.crosswalks:
            if cw in ped_crossing:
                return False
        return self._exit_space(conn.exit_lane, j, agent) >= agent.length + 3.0

    def _idm(self, agent: LaneAgent, v0: float, gap: float, v_lead: float) -> float:
        v = agent.v
        s_star = agent.min_gap_m + max(0.0, v * agent.headway_s + v * (v - v_lead) / (2.0 * math.sqrt(agent.a_max * agent.b_comf)))
        if gap <= 0.05:
            return -MAX_BRAKE_MPS2
        return agent.a_max * (1.0 - (v / v0) ** 4 - (s_star / gap) ** 2)

    def _speed_constraints(self, agent: LaneAgent) -> tuple[float, float]:
        """``(v0, a_max_zone)``: curve-limited desired speed here and braking for curves ahead."""
        segs = self.segments
        v0 = agent.desired_speed
        a_zone = math.inf
        v = agent.v
        cum = -agent.s
        for seg_id in agent.route:
            seg = segs[seg_id]
            for z0, z1, vz in seg.speed_zones:
                d = cum + z0
                if d <= 0.0 < cum + z1 + agent.front_ext:
                    v0 = min(v0, vz)
                elif d > 0.0 and v > vz:
                    a_zone = min(a_zone, -(v * v - vz * vz) / (2.0 * max(d, 0.5)))
            cum += seg.length
            if cum > 60.0:
                break
        return max(v0, 0.5), a_zone

    # ---- the step ---------------------------------------------------------------------

    def step(self, dt: float, time_s: float, ped_crossing: set[int]) -> None:
        """Advance all lane agents by ``dt`` seconds; ``ped_crossing`` holds the crosswalks
        with a pedestrian on them."""
        self.time_s = time_s
        segs = self.segments
        agents = self.agents
        self._register()
        approaching: list[list[LaneAgent]] = [[] for _ in self.junctions]
        for a in agents:
            a.ns_junction, a.ns_connector, a.ns_dist = self._next_stop(a)
            if a.ns_junction >= 0:
                approaching[a.ns_junction].append(a)
                junction = self.junctions[a.ns_junction]
                arm = junction.arms[segs[a.ns_connector].entry_arm]
                if arm.stop_sign:
                    if a.stop_junction != a.ns_junction:
                        a.stop_junction, a.stop_since = a.ns_junction, -1.0
                    if a.stop_since < 0 and a.v < 0.2 and a.ns_dist < 2.5:
                        a.stop_since = time_s
        self._approaching = approaching
        for a in agents:
            a.leader_gap, a.leader_v, a.leader = self._leader(a)
        for a in agents:
            a.control_ok = self._control_ok(a)
            lead = a.leader
            a.queue_head = a.ns_junction >= 0 and not (
                lead is not None
                and a.leader_gap < a.ns_dist
                and lead.ns_junction == a.ns_junction
                and not any(h[0] == a.ns_junction for h in lead.holds)
            )

        for a in agents:
            v0, a_zone = self._speed_constraints(a)
            gap, v_lead = a.leader_gap, a.leader_v
            acc = a.a_max * (1.0 - (a.v / v0) ** 4)
            if gap < LEADER_HORIZON_M:
                acc = min(acc, self._idm(a, v0, gap, v_lead))
            acc = min(acc, a_zone)
            if a.ns_junction >= 0:
                allowed = self._may_enter(a, ped_crossing)
                commit_distance = a.v * a.v / (2.0 * a.b_comf) + 0.5 * a.v + 1.5
                if allowed and a.ns_dist <= commit_distance:
                    self.commits[a.ns_junction][a.track_id] = (a, a.ns_connector)
                    a.holds.append([a.ns_junction, a.ns_connector, False])
                    a.stop_since = -1.0
                    a.stop_junction = -1
                elif not allowed:
                    acc = min(acc, self._idm(a, v0, a.ns_dist - 0.5 + a.min_gap_m, 0.0))
            if a.merge_offset > 0.0 and a.merge_u < PULL_OUT_LENGTH_M:
                acc = min(acc, 1.0)  # pull out gently
            if a.park_lane >= 0 and a.route[0] == a.park_lane:
                acc = min(acc, self._idm(a, min(v0, 6.0), a.park_s - a.s + a.min_gap_m, 0.0))
            a.accel = max(-MAX_BRAKE_MPS2, min(acc, a.a_max))
            if a.v < 0.05 and a.accel < 0.2:
                a.accel = 0.0
                a.v = 0.0

        for a in agents:
            self._move(a, dt)

        self.reserved_crosswalks = set()
        for commits in self.commits:
            for _, conn in commits.values():
                self.reserved_crosswalks.update(segs[conn].crosswalks)
        imminent = set()
        for a in agents:
            if a.ns_junction >= 0 and a.control_ok and not any(h[0] == a.ns_junction for h in a.holds):
                if a.ns_dist < a.v * a.v / (2.0 * a.b_comf) + 0.5 * a.v + 10.0:
                    imminent.update(segs[a.ns_connector].crosswalks)
        self.imminent_crosswalks = imminent
        self._finish_parking()
        self._maybe_pull_out(dt)
        if self._pending_parkings > 0:
            self._maybe_start_parking()

    def _move(self, a: LaneAgent, dt: float) -> None:
        segs = self.segments
        v_new = min(max(0.0, a.v + a.accel * dt), HARD_SPEED_LIMIT_MPS)
        v_avg = 0.5 * (a.v + v_new)
        # Pure pursuit on the (offset) centreline.
        look = max(3.0 if a.kind != "cyclist" else 2.5, min(1.5 + 0.45 * a.v, 9.0), 0.8 * a.wheelbase)
        line, s_look = self._route_locate(a, a.s + look)
        px, py, dx, dy = line.pose_at(s_look)
        # In curves the rear axle runs inside the lane so that a point TRACKING_POINT x
        # wheelbase ahead of it stays on the centreline (long vehicles sweep less).
        lateral = a.lateral - 0.5 * line.curvature_at(s_look) * (TRACKING_POINT * a.wheelbase) ** 2
        if a.merge_offset > 0.0:
            t = min(1.0, (a.merge_u + look) / PULL_OUT_LENGTH_M)
            lateral += a.merge_offset * (1.0 - t * t * (3.0 - 2.0 * t))
        if a.park_lane >= 0 and a.route[0] == a.park_lane:
            # Drift into the parking strip over the last PARK_RAMP_M before the spot.
            t = min(1.0, max(0.0, 1.0 - (a.park_s - 1.5 - a.s - look) / PARK_RAMP_M))
            lateral += self.town.params.parking_offset_m * t * t * (3.0 - 2.0 * t)
        tx = px + lateral * dy - a.x
        ty = py - lateral * dx - a.y
        c, s = math.cos(a.yaw), math.sin(a.yaw)
        local_x = c * tx + s * ty
        local_y = -s * tx + c * ty
        dist2 = max(local_x * local_x + local_y * local_y, 1e-6)
        steer = math.atan(2.0 * a.wheelbase * local_y / dist2)
        a.steer = max(-a.max_steer, min(a.max_steer, steer))
        a.yaw_rate = v_avg * math.tan(a.steer) / a.wheelbase
        yaw_mid = a.yaw + 0.5 * a.yaw_rate * dt
        a.x += v_avg * math.cos(yaw_mid) * dt
        a.y += v_avg * math.sin(yaw_mid) * dt
        a.yaw = (a.yaw + a.yaw_rate * dt + math.pi) % (2 * math.pi) - math.pi
        a.v = v_new
        a.merge_u += v_avg * dt
        if a.merge_offset > 0.0 and a.merge_u > PULL_OUT_LENGTH_M:
            a.merge_offset = 0.0
        # Track the rear axle's arc length along the route (two Newton steps).
        s_new = a.s + v_avg * dt
        for _ in range(2):
            qx, qy, ux, uy = self._route_pose(a, s_new)
            s_new += (a.x - qx) * ux + (a.y - qy) * uy
        s_new = max(s_new, a.s - 0.5)
        a.route_ahead -= s_new - a.s
        a.s = s_new
        while a.s >= segs[a.route[0]].length and len(a.route) > 1:
            a.s -= segs[a.route[0]].length
            a.prev_seg = a.route.pop(0)
        if a.route_ahead < ROUTE_HORIZON_M:
            self._extend_route(a)
        # Release junction reservations once the rear has left the connector.
        if a.holds:
            current = a.route[0]
            keep = []
            for hold in a.holds:
                j, conn, entered = hold
                if current == conn:
                    hold[2] = True
                    keep.append(hold)
                    continue
                exit_lane = segs[conn].exit_lane
                if entered and (current != exit_lane or a.s - a.rear_overhang > 0.0):
                    self.commits[j].pop(a.track_id, None)
                    continue
                if not entered and conn not in a.route and current != exit_lane:
                    self.commits[j].pop(a.track_id, None)
                    continue
                if current == exit_lane:
                    hold[2] = True
                keep.append(hold)
            a.holds = keep
        if a.v < 0.05:
            a.stopped_time += dt
        else:
            a.stopped_time = 0.0

    # ---- parked vehicles pulling out ---------------------------------------------------

    def _maybe_pull_out(self, dt: float) -> None:
        rate = self.config.pull_out_rate_per_s
        if rate <= 0 or not self.parked or self.rng.random() >= rate * dt:
            return
        order = self.rng.permutation(len(self.parked))
        for k in order[:10]:
            p = self.parked[int(k)]
            if self._can_pull_out(p):
                self._start_pull_out(p)
                return

    def _can_pull_out(self, p: ParkedVehicle) -> bool:
        ahead = math.inf
        for q in self.parked:
            if q is not p and q.lane == p.lane and q.s_center > p.s_center:
                ahead = min(ahead, (q.s_center - q.length / 2) - (p.s_center + p.length / 2))
        if ahead < 6.5:
            return False
        lane = self.segments[p.lane]
        s_axle = p.s_center - (p.length / 2 - p.rear_overhang)
        for a in self._primary.get(p.lane, ()):
            if s_axle - 35.0 < a.s < s_axle + p.length + 12.0:
                return False
        if s_axle < 40.0:
            for feeder in self._feeders.get(p.lane, ()):
                for a in self._primary.get(feeder, ()):
                    if self.segments[feeder].length - a.s + s_axle < 40.0:
                        return False
        return lane.end_junction >= 0 or lane.leads_to_dead_end

    def _start_pull_out(self, p: ParkedVehicle) -> None:
        self.parked.remove(p)
        self._pending_parkings += 1  # someone else will park, keeping the balance
        agent = LaneAgent(p.track_id, p.kind, self.rng)
        self._init_agent(agent, (p.length, p.width, p.height, p.rear_overhang, p.wheelbase), VEHICLE_TYPES[p.kind])
        agent.x, agent.y, agent.yaw = p.x, p.y, p.yaw
        agent.route = [p.lane]
        agent.s = p.s_center - (p.length / 2 - p.rear_overhang)
        agent.merge_offset = self.town.params.parking_offset_m
        agent.merge_u = 0.0
        self._extend_route(agent)
        self.agents.append(agent)


    # ---- moving vehicles parking -------------------------------------------------------

    def _free_spot(self, agent: LaneAgent) -> float | None:
        """Rear-axle arc length of a free parking spot ahead on the agent's lane, or None."""
        seg = self.segments[agent.route[0]]
        if not seg.parking:
            return None
        taken = [
            (q.s_center - q.length / 2 - 1.0, q.s_center + q.length / 2 + 1.0) for q in self.parked if q.lane == seg.index
        ]
        taken += [  # spots other vehicles are heading for
            (o.park_s - o.rear_overhang - PARK_RAMP_M, o.park_s - o.rear_overhang + o.length + 1.0)
            for o in self.agents
            if o.park_lane == seg.index
        ]
        taken.sort()
        nearest = agent.s + max(25.0, agent.v * agent.v / 2.0 + 12.0)
        need = agent.length + PARK_RAMP_M
        for a, b in seg.parking:
            start = max(a, nearest - agent.rear_overhang)
            for lo, hi in taken + [(b, b)]:
                if hi <= start:
                    continue
                if min(lo, b) - start >= need:
                    front = min(lo, b) - 1.0
                    return front - agent.length + agent.rear_overhang
                start = max(start, hi)
        return None

    def _maybe_start_parking(self) -> None:
        order = self.rng.permutation(len(self.agents))
        for k in order[:12]:
            a = self.agents[int(k)]
            if a.is_ego or a.kind not in ("car", "van") or a.park_lane >= 0 or a.merge_offset > 0.0 or a.holds:
                continue
            spot = self._free_spot(a)
            if spot is not None:
                a.park_lane = a.route[0]
                a.park_s = spot
                self._pending_parkings -= 1
                return

    def _finish_parking(self) -> None:
        for a in list(self.agents):
            if a.park_lane < 0:
                continue
            if a.route[0] != a.park_lane:
                a.park_lane = -1  # missed it (should not happen); drive on
                continue
            if a.v < 0.05 and a.park_s - a.s < 0.6:
                lane = self.segments[a.park_lane]
                s_center = a.s + 0.5 * a.length - a.rear_overhang
                self.parked.append(
                    ParkedVehicle(a.track_id, a.kind, lane.index, s_center, a.x, a.y, a.yaw, a.length, a.width,
                                  a.height, a.rear_overhang, a.wheelbase)
                )
                for j, _, _ in a.holds:
                    self.commits[j].pop(a.track_id, None)
                self.agents.remove(a)


# --------------------------------------------------------------------------------------
# Pedestrians
# --------------------------------------------------------------------------------------


class Pedestrian:
    """A person: position ``x, y`` (m), ``heading`` (rad), actual speed ``v`` and desired
    walking speed ``v_des`` (m/s). Walkers follow ``edge`` of the pedestrian network in
    ``direction`` (+1 along the edge's path, -1 against it); ``u`` is the distance walked
    along it by the point they chase; ``lateral`` their offset to the right of travel."""

    __slots__ = (
        "track_id", "length", "width", "height", "x", "y", "heading", "v", "vx", "vy", "v_des",
        "state", "edge", "direction", "u", "lateral", "pending", "timer", "blocked_time", "wait_time",
    )


class Pedestrians:
    """Every pedestrian of the world."""

    def __init__(self, town: Town, config, rng: np.random.Generator, next_track_id: int):
        self.town = town
        self.rng = rng
        self.people: list[Pedestrian] = []
        self._next_track_id = next_track_id
        n = config.num_pedestrians
        n_standing = min(int(round(config.standing_pedestrian_fraction * n)), len(town.standing_spots))
        walk_edges = [e for e in town.ped_edges if e.crosswalk < 0]
        lengths = np.array([e.path.length for e in walk_edges])
        spots = rng.permutation(len(town.standing_spots))[:n_standing]
        for k in spots:
            x, y, heading = town.standing_spots[int(k)]
            person = self._new_person(rng)
            person.x, person.y, person.heading = float(x), float(y), float(heading)
            person.state = PED_STANDING
            person.v_des = 0.0
            self.people.append(person)
        for _ in range(n - n_standing):
            person = self._new_person(rng)
            for _attempt in range(200):
                edge = walk_edges[int(rng.choice(len(walk_edges), p=lengths / lengths.sum()))]
                person.edge = edge.index
                person.direction = 1 if rng.random() < 0.5 else -1
                person.u = float(rng.uniform(1.0, max(1.5, edge.path.length - 1.0)))
                person.x, person.y, person.heading = self._carrot(person)
                if not self._overlaps(person, person.x, person.y, person.heading, np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), strict=True):
                    break
            person.state = PED_WALKING
            self.people.append(person)

    def _new_person(self, rng) -> Pedestrian:
        p = Pedestrian()
        p.track_id = self._next_track_id
        self._next_track_id += 1
        size = float(rng.uniform(0.5, 0.7))
        p.length = p.width = size
        p.height = float(np.clip(rng.normal(1.72, 0.08), 1.5, 1.95))
        speed = rng.normal(1.3, 0.25) if rng.random() < 0.9 else rng.uniform(0.5, 0.9)
        p.v_des = float(np.clip(speed, 0.5, 1.8))
        p.v = p.vx = p.vy = 0.0
        p.heading = 0.0
        p.edge = -1
        p.direction = 1
        p.u = 0.0
        p.lateral = float(rng.uniform(*PED_LATERAL_RANGE_M))
        p.pending = -1
        p.timer = 0.0
        p.blocked_time = 0.0
        p.wait_time = 0.0
        return p

    def _carrot(self, p: Pedestrian) -> tuple[float, float, float]:
        path = self.town.ped_edges[p.edge].path
        s = p.u if p.direction > 0 else path.length - p.u
        x, y, dx, dy = path.pose_at(min(max(s, 0.0), path.length))
        dx, dy = dx * p.direction, dy * p.direction
        return x + p.lateral * dy, y - p.lateral * dx, math.atan2(dy, dx)

    def crossing(self) -> set[int]:
        """Crosswalks with a pedestrian on them (or about to step on)."""
        return {self.town.ped_edges[p.edge].crosswalk for p in self.people if p.state == PED_CROSSING}

    def _overlaps(self, me: Pedestrian, x, y, heading, v_centers, v_yaws, v_halves, strict=False) -> bool:
        """Whether moving ``me`` to ``(x, y, heading)`` would make any overlap (with a small
        margin) with another pedestrian or a vehicle appear or get deeper (``strict``: any
        overlap at all)."""
        others = [q for q in self.people if q is not me and abs(q.x - x) < 1.5 and abs(q.y - y) < 1.5]
        centers = [(q.x, q.y) for q in others]
        yaws = [q.heading for q in others]
        halves = [(q.length / 2, q.width / 2) for q in others]
        half = np.array([me.length / 2 + 0.02, me.width / 2 + 0.02])
        if len(v_centers):
            near = (np.abs(v_centers[:, 0] - x) < 8.0) & (np.abs(v_centers[:, 1] - y) < 8.0)
            centers += v_centers[near].tolist()
            yaws += v_yaws[near].tolist()
            halves += (v_halves[near] + 0.15).tolist()
        if not centers:
            return False
        centers = np.array(centers)
        yaws = np.array(yaws)
        halves = np.array(halves)
        depth = box_penetration(np.array([x, y]), heading, half, centers, yaws, halves)
        if not np.any(depth > 0.0):
            return False
        if strict:
            return True
        now = box_penetration(np.array([me.x, me.y]), me.heading, half, centers, yaws, halves)
        return bool(np.any((depth > 0.0) & (depth > now + 1e-9)))

    def _may_cross(self, p: Pedestrian, crosswalk: int, time_s: float, traffic: Traffic) -> bool:
        cw = self.town.crosswalks[crosswalk]
        junction = self.town.junctions[cw.junction]
        if junction.control == CONTROL_SIGNAL:
            state, green_left = junction.signal_state(cw.walk_phase, time_s)
            if state != SIGNAL_GREEN or green_left < cw.road_width_m / p.v_des + 1.0:
                return False
        return crosswalk not in traffic.reserved_crosswalks and crosswalk not in traffic.imminent_crosswalks

    def _choose_next_edge(self, p: Pedestrian, node: int, came_from: int) -> tuple[int, int]:
        options = [(e, d) for e, d in self.town.ped_node_edges[node] if e != came_from]
        if not options:
            options = self.town.ped_node_edges[node]
        weights = np.array([0.6 if self.town.ped_edges[e].crosswalk >= 0 else 1.0 for e, _ in options])
        k = int(self.rng.choice(len(options), p=weights / weights.sum()))
        return options[k]

    def step(self, dt: float, time_s: float, traffic: Traffic, v_centers, v_yaws, v_halves) -> None:
        """Advance every pedestrian by ``dt``; ``v_*``: boxes of the lane agents (to avoid)."""
        rng = self.rng
        edges = self.town.ped_edges
        for p in self.people:
            x0, y0 = p.x, p.y
            if p.state == PED_STANDING:
                p.v = p.vx = p.vy = 0.0
                continue
            if p.state == PED_PAUSED:
                p.timer -= dt
                if p.timer <= 0.0:
                    p.state = PED_WALKING
                p.v = p.vx = p.vy = 0.0
                continue
            if p.state == PED_WAITING:
                p.wait_time += dt
                if self._may_cross(p, p.pending, time_s, traffic):
                    cw_edge = edges[self.town.crosswalks[p.pending].edge]
                    node = edges[p.edge].end_node if p.direction > 0 else edges[p.edge].start_node
                    p.edge = cw_edge.index
                    p.direction = 1 if cw_edge.start_node == node else -1
                    p.u = 0.0
                    p.state = PED_CROSSING
                    p.pending = -1
                elif p.wait_time > 80.0:
                    # Give up on this crossing and walk on along the sidewalk.
                    node = edges[p.edge].end_node if p.direction > 0 else edges[p.edge].start_node
                    options = [(e, d) for e, d in self.town.ped_node_edges[node] if edges[e].crosswalk < 0]
                    options = options or self.town.ped_node_edges[node]
                    e, d = options[int(rng.integers(len(options)))]
                    p.edge, p.direction, p.u = e, d, 0.0
                    p.state = PED_WALKING
                    p.pending = -1
                else:
                    p.v = p.vx = p.vy = 0.0
                    continue
            # Advance the chased point, switching edges at the nodes.
            cx, cy, _ = self._carrot(p)
            if math.hypot(cx - p.x, cy - p.y) < 1.0:
                p.u += p.v_des * dt
            edge = edges[p.edge]
            if p.u >= edge.path.length:
                node = edge.end_node if p.direction > 0 else edge.start_node
                overflow = p.u - edge.path.length
                nxt, d = self._choose_next_edge(p, node, edge.index)
                if p.state == PED_CROSSING:
                    p.state = PED_WALKING
                if edges[nxt].crosswalk >= 0 and p.state == PED_WALKING:
                    p.state = PED_WAITING
                    p.pending = edges[nxt].crosswalk
                    p.wait_time = 0.0
                    p.u = edge.path.length
                else:
                    p.edge, p.direction, p.u = nxt, d, overflow
            cx, cy, _ = self._carrot(p)
            # Step towards it unless that would touch someone.
            dx, dy = cx - p.x, cy - p.y
            dist = math.hypot(dx, dy)
            step_len = min(p.v_des * dt, dist)
            moved = False
            if step_len > 1e-4:
                ux, uy = dx / dist, dy / dist
                # Straight at the target (turning to face it); after a while blocked, side
                # steps, to the right first so two people facing each other pass, without
                # turning the body (which could touch the other).
                candidates = [(0.0, False), (0.0, True)]
                if p.blocked_time > 1.0:
                    candidates += [(turn, True) for turn in (-0.6, -1.2, -1.8, 0.6, 1.2, 1.8)]
                for turn, keep_heading in candidates:
                    c, s = math.cos(turn), math.sin(turn)
                    mx, my = c * ux - s * uy, s * ux + c * uy
                    nx_, ny_ = p.x + step_len * mx, p.y + step_len * my
                    heading = p.heading if keep_heading else math.atan2(my, mx)
                    if not self._overlaps(p, nx_, ny_, heading, v_centers, v_yaws, v_halves):
                        p.x, p.y, p.heading = nx_, ny_, heading
                        moved = True
                        break
                p.blocked_time = 0.0 if moved else p.blocked_time + dt
            else:
                p.blocked_time = 0.0
            p.vx, p.vy = (p.x - x0) / dt, (p.y - y0) / dt
            p.v = math.hypot(p.vx, p.vy)
            if p.state == PED_WALKING and rng.random() < 0.01 * dt:
                p.state = PED_PAUSED
                p.timer = float(rng.uniform(2.0, 10.0))


# --------------------------------------------------------------------------------------
# Shapes the LiDAR sees
# --------------------------------------------------------------------------------------


@dataclass
class ActorBoxes:
    """Label boxes of a set of actors, world frame (all arrays have ``N`` rows).

    center ``(N, 3)`` box centre (bottom on the terrain), size ``(N, 3)`` length/width/
    height, heading ``(N,)``, velocity ``(N, 3)`` of the box centre (m/s), plus per actor
    kind (``"car"``, ``"van"``, ``"truck"``, ``"bus"``, ``"cyclist"``, ``"pedestrian"``),
    class_id, track_id, rear_overhang and wheelbase (vehicles; 0 for pedestrians).
    """

    kind: list[str]
    class_id: np.ndarray
    track_id: np.ndarray
    center: np.ndarray
    size: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    rear_overhang: np.ndarray
    wheelbase: np.ndarray


def actor_primitives(boxes: ActorBoxes, first_object: int):
    """Solid shapes for actor boxes; ``object`` indices start at ``first_object``.

    Returns lists ``(box_center, box_size, box_yaw, box_object, cyl_xy, cyl_radius, cyl_z,
    cyl_object, sph_center, sph_radius, sph_object)`` of numpy arrays to concatenate.
    Vehicles: lower body, cabin or cargo box and two axle blocks (so rays pass between
    the body and the ground only between the wheels); cyclists: frame, rider and head;
    pedestrians: a body cylinder and a head sphere.
    """
    out = [[] for _ in range(11)]
    if len(boxes.kind) == 0:
        return out
    kinds = np.array(boxes.kind)
    ground = boxes.center[:, 2] - 0.5 * boxes.size[:, 2]
    obj_all = first_object + np.arange(len(kinds), dtype=np.int32)

    def add_boxes(idx, x_off, length, width, z0, z1):
        yaw = boxes.heading[idx]
        c = boxes.center[idx]
        cx = c[:, 0] + x_off * np.cos(yaw)
        cy = c[:, 1] + x_off * np.sin(yaw)
        g = ground[idx]
        out[0].append(np.stack([cx, cy, g + 0.5 * (z0 + z1)], axis=1))
        out[1].append(np.stack([np.broadcast_to(length, cx.shape), np.broadcast_to(width, cx.shape), z1 - z0], axis=1))
        out[2].append(yaw)
        out[3].append(obj_all[idx])

    for kind in ("car", "van", "truck", "bus"):
        idx = np.nonzero(kinds == kind)[0]
        if len(idx) == 0:
            continue
        L, W, H = boxes.size[idx, 0], boxes.size[idx, 1], boxes.size[idx, 2]
        ro, wb = boxes.rear_overhang[idx], boxes.wheelbase[idx]
        clearance = np.minimum(0.11 * H, 0.35)
        if kind == "car":
            add_boxes(idx, 0.0, L, W, clearance, 0.56 * H)
            add_boxes(idx, -0.06 * L, 0.5 * L, W - 0.12, 0.56 * H, H)
        elif kind == "truck":
            add_boxes(idx, 0.5 * L - 1.1, np.full_like(L, 2.2), W, clearance + 0.1, 0.85 * H)
            add_boxes(idx, -0.5 * L + 0.5 * (L - 2.5), L - 2.5, W, 0.3 * H, H)
        else:
            add_boxes(idx, 0.0, L, W, clearance, H)
        rear_axle = -0.5 * L + ro
        for axle in (rear_axle, rear_axle + wb):
            add_boxes(idx, axle, np.full_like(L, 0.62), W - 0.06, np.zeros_like(L), clearance + 0.12)

    idx = np.nonzero(kinds == "cyclist")[0]
    if len(idx):
        L, W, H = boxes.size[idx, 0], boxes.size[idx, 1], boxes.size[idx, 2]
        add_boxes(idx, np.zeros_like(L), L, np.full_like(L, 0.12), np.full_like(L, 0.05), 0.55 * H)
        add_boxes(idx, -0.08 * L, np.full_like(L, 0.45), W, 0.5 * H, 0.86 * H)
        yaw = boxes.heading[idx]
        hx = boxes.center[idx, 0] - 0.02 * L * np.cos(yaw)
        hy = boxes.center[idx, 1] - 0.02 * L * np.sin(yaw)
        out[8].append(np.stack([hx, hy, ground[idx] + H - 0.12], axis=1))
        out[9].append(np.full(len(idx), 0.12))
        out[10].append(obj_all[idx])

    idx = np.nonzero(kinds == "pedestrian")[0]
    if len(idx):
        W, H = boxes.size[idx, 1], boxes.size[idx, 2]
        g = ground[idx]
        out[4].append(boxes.center[idx, :2])
        out[5].append(0.42 * W)
        out[6].append(np.stack([g - 0.05, g + H - 0.22], axis=1))
        out[7].append(obj_all[idx])
        out[8].append(np.stack([boxes.center[idx, 0], boxes.center[idx, 1], g + H - 0.11], axis=1))
        out[9].append(np.full(len(idx), 0.11))
        out[10].append(obj_all[idx])
    return out
