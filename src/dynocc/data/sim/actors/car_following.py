"""Longitudinal model of lane agents: leaders on the route, IDM, curve speed limits.

The Intelligent Driver Model (IDM) acts against the nearest agent ahead along the
agent's planned route (including the ego), and braking is planned for curve speed
limits ahead. Part of :class:`~dynocc.data.sim.actors.traffic.Traffic` (a mixin).
Metres, m/s, m/s^2.
"""

from __future__ import annotations

import math

from dynocc.data.sim.actors.constants import LEADER_HORIZON_M, MAX_BRAKE_MPS2
from dynocc.data.sim.actors.lane_agent import LaneAgent


class CarFollowingMixin:
    """Occupancy of the lane segments, leaders, IDM acceleration and curve limits."""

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

    def _idm(self, agent: LaneAgent, v0: float, gap: float, v_lead: float) -> float:
        v = agent.v
        s_star = agent.min_gap_m + max(
            0.0,
            v * agent.headway_s + v * (v - v_lead) / (2.0 * math.sqrt(agent.a_max * agent.b_comf)),
        )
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
