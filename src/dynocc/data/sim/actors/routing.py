"""Lane agents' routes: random successors along the lane graph and route positions.

Part of :class:`~dynocc.data.sim.actors.traffic.Traffic` (a mixin). Arc lengths in metres.
"""

from __future__ import annotations

import numpy as np

from dynocc.data.sim.actors.constants import ROUTE_HORIZON_M
from dynocc.data.sim.actors.lane_agent import LaneAgent
from dynocc.data.sim.town import TURN_LEFT, TURN_RIGHT, TURN_STRAIGHT


class RoutingMixin:
    """Plans routes ahead and locates positions along them."""

    def _choose_successor(self, agent: LaneAgent, seg_id: int) -> int:
        options = self.segments[seg_id].successors
        if len(options) == 1:
            return options[0]
        leader = agent.convoy_leader
        if leader is not None and seg_id in leader.route[:-1]:
            return leader.route[leader.route.index(seg_id) + 1]  # keep following it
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
