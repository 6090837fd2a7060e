"""The traffic model shared by moving vehicles, cyclists and the ego: :class:`Traffic`.

World frame (x east, y north, z up), metres, seconds, radians.

* Longitudinal (``car_following``): the Intelligent Driver Model (IDM) against the nearest
  agent ahead along the agent's planned route (including the ego), against the stop line
  when the agent may not enter the junction, and against curve speed limits ahead.
* Lateral (``bicycle_model``): a kinematic bicycle model about the rear axle; the front
  wheel angle comes from pure pursuit of a point ahead on the lane centreline (cyclists
  keep 0.9 m right of it; vehicles pulling out of a parking spot follow a lateral offset
  that decays to zero).
* Junctions (``right_of_way``): traffic signals (two phases with yellow and all-red),
  all-way stops (first come, first served after a full stop) and priority junctions (the
  minor arm stops and yields). Turning movements yield to conflicting movements of higher
  rank (gap acceptance). An agent *commits* to a junction when it is allowed in and can
  no longer stop comfortably; no two committed agents have conflicting movements, an
  agent only commits if its exit lane has room (no gridlock) and if no pedestrian is on
  the crosswalks it drives over.
* Parking (``parking``), setup (``placement``) and routes (``routing``).

:class:`Traffic` combines those mixins and runs one time step in :meth:`Traffic.step`.
"""

from __future__ import annotations

import numpy as np

from dynocc.data.sim.actors.bicycle_model import BicycleModelMixin
from dynocc.data.sim.actors.car_following import CarFollowingMixin
from dynocc.data.sim.actors.constants import (
    LEADER_HORIZON_M,
    MAX_BRAKE_MPS2,
    PULL_OUT_LENGTH_M,
)
from dynocc.data.sim.actors.lane_agent import LaneAgent
from dynocc.data.sim.actors.parking import ParkedVehicle, ParkingMixin
from dynocc.data.sim.actors.placement import PlacementMixin
from dynocc.data.sim.actors.right_of_way import RightOfWayMixin
from dynocc.data.sim.actors.routing import RoutingMixin
from dynocc.data.sim.town import Town


class Traffic(
    PlacementMixin,
    RoutingMixin,
    RightOfWayMixin,
    CarFollowingMixin,
    BicycleModelMixin,
    ParkingMixin,
):
    """All lane agents (the ego is ``agents[0]``, track id 0) and the parked vehicles.

    ``commits[j]`` maps the track id of every agent allowed into junction ``j`` to
    ``(agent, connector)`` until its rear has left the junction. Each pull-out schedules a
    parking manoeuvre of some moving car so the numbers of parked and moving vehicles stay
    balanced over long runs.
    """

    def __init__(
        self,
        town: Town,
        config,
        rng: np.random.Generator,
        ego_rng: np.random.Generator,
        next_track_id: int = 1,
    ):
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
            if (
                a.ns_junction >= 0
                and a.control_ok
                and not any(h[0] == a.ns_junction for h in a.holds)
            ):
                if a.ns_dist < a.v * a.v / (2.0 * a.b_comf) + 0.5 * a.v + 10.0:
                    imminent.update(segs[a.ns_connector].crosswalks)
        self.imminent_crosswalks = imminent
        self._finish_parking()
        self._maybe_pull_out(dt)
        if self._pending_parkings > 0:
            self._maybe_start_parking()
