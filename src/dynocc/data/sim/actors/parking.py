"""Parked vehicles: pulling out into traffic and moving cars parking in free spots.

Parked vehicles stand in the parking strips (labelled, speed 0) and pull out into traffic
at random times when there is a gap; for every pull-out some moving car later slows down
and parks in a free spot ahead, so the mix stays balanced over long runs.

:class:`ParkingMixin` is part of :class:`~dynocc.data.sim.actors.traffic.Traffic`.
Metres, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dynocc.data.sim.actors.constants import PARK_RAMP_M
from dynocc.data.sim.actors.lane_agent import LaneAgent
from dynocc.data.sim.actors.vehicle_types import VEHICLE_TYPES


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


class ParkingMixin:
    """Pull-outs of parked vehicles and parking manoeuvres of moving cars."""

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
        self._init_agent(
            agent,
            (p.length, p.width, p.height, p.rear_overhang, p.wheelbase),
            VEHICLE_TYPES[p.kind],
        )
        agent.x, agent.y, agent.yaw = p.x, p.y, p.yaw
        agent.route = [p.lane]
        agent.s = p.s_center - (p.length / 2 - p.rear_overhang)
        agent.merge_offset = self.town.parking_offset_m(p.lane)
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
            (q.s_center - q.length / 2 - 1.0, q.s_center + q.length / 2 + 1.0)
            for q in self.parked
            if q.lane == seg.index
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
            if (
                a.is_ego
                or a.kind not in ("car", "van")
                or a.park_lane >= 0
                or a.merge_offset > 0.0
                or a.holds
            ):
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
                    ParkedVehicle(
                        a.track_id,
                        a.kind,
                        lane.index,
                        s_center,
                        a.x,
                        a.y,
                        a.yaw,
                        a.length,
                        a.width,
                        a.height,
                        a.rear_overhang,
                        a.wheelbase,
                    )
                )
                for j, _, _ in a.holds:
                    self.commits[j].pop(a.track_id, None)
                self.agents.remove(a)
