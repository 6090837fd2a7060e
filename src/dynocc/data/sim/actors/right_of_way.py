"""Junction rules for lane agents: next stop line, signal / sign control, entry permission.

Traffic signals (two phases with yellow and all-red), all-way stops (first come, first
served after a full stop) and priority junctions (the minor arm stops and yields).
Turning movements yield to conflicting movements of higher rank (gap acceptance). An
agent may enter only if no committed agent has a conflicting movement, its exit lane has
room (no gridlock) and no pedestrian is on the crosswalks it drives over.

Deadlock breakers: a vehicle standing at its line is no gap to wait for (it is held up
itself, and commits keep conflicting entries apart); at an all-way stop an earlier arrival
whose exit or crosswalk is blocked does not hold the others; and a queue head that has
waited longer than ``PATIENCE_S`` at its line takes the right of way from conflicting
approaches with a shorter wait that can still stop comfortably (they yield to it), so no
arm starves behind a steady stream on the major road.

Part of :class:`~dynocc.data.sim.actors.traffic.Traffic` (a mixin). Metres, seconds.
"""

from __future__ import annotations

import math

from dynocc.data.sim.actors.constants import GAP_ACCEPTANCE_S, PATIENCE_S, STOP_HORIZON_M
from dynocc.data.sim.actors.lane_agent import LaneAgent
from dynocc.data.sim.town import (
    CONTROL_ALL_STOP,
    CONTROL_SIGNAL,
    SIGNAL_GREEN,
    SIGNAL_YELLOW,
    TURN_LEFT,
)


class RightOfWayMixin:
    """Which stop line comes next and whether an agent may pass it now."""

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
                    # A left-turner waiting at the line goes when oncoming traffic stops.
                    return True
                return agent.ns_dist < agent.v * agent.v / (2 * 3.0)
            return False
        if arm.stop_sign:
            return (
                agent.stop_junction == j
                and agent.stop_since >= 0
                and self.time_s - agent.stop_since >= 1.0
            )
        return True

    def _exit_space(self, exit_lane: int, junction: int, me: LaneAgent) -> float:
        seg = self.segments[exit_lane]
        free = seg.length
        for a in self._primary.get(exit_lane, ()):
            if a is not me:
                free = min(free, a.s - a.rear_overhang)
        for other, conn in self.commits[junction].values():
            if (
                other is not me
                and self.segments[conn].exit_lane == exit_lane
                and other.route[0] != exit_lane
            ):
                free -= other.length + 2.5
        return free

    def _blocked_beyond_line(self, agent: LaneAgent, ped_crossing: set[int]) -> bool:
        """Whether ``agent``'s exit lane is full or a pedestrian is on its crosswalks."""
        conn = self.segments[agent.ns_connector]
        if any(cw in ped_crossing for cw in conn.crosswalks):
            return True
        return self._exit_space(conn.exit_lane, agent.ns_junction, agent) < agent.length + 3.0

    @staticmethod
    def _can_stop(agent: LaneAgent) -> bool:
        """Whether ``agent`` can still stop comfortably before its next stop line."""
        return agent.ns_dist > agent.v * agent.v / (2.0 * agent.b_comf) + 0.5 * agent.v

    @staticmethod
    def _waited_longer(a: LaneAgent, b: LaneAgent) -> bool:
        """Whether ``a`` has stood at its line longer than ``b`` (ties: lower track id)."""
        return (a.stopped_time, -a.track_id) > (b.stopped_time, -b.track_id)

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
                if (
                    other.stop_since < agent.stop_since
                    and junction.conflicts[m, om]
                    and not self._blocked_beyond_line(other, ped_crossing)
                ):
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
        patient = agent.stopped_time > PATIENCE_S
        yields = self._can_stop(agent)
        for other in self._approaching[j]:
            # Only the first vehicle of each queue can take the right of way.
            if other is agent or not other.control_ok or not other.queue_head:
                continue
            oseg = self.segments[other.ns_connector]
            if not junction.conflicts[m, oseg.movement]:
                continue
            if (
                yields
                and other.stopped_time > PATIENCE_S
                and self._waited_longer(other, agent)
                and not self._blocked_beyond_line(other, ped_crossing)
            ):
                return False  # a long wait at the line takes the right of way
            if oseg.rank <= conn.rank or other.v < 0.5:
                continue
            if patient and self._waited_longer(agent, other) and self._can_stop(other):
                continue
            if other.ns_dist / max(other.v, 1.5) < GAP_ACCEPTANCE_S:
                return False
        for cw in conn.crosswalks:
            if cw in ped_crossing:
                return False
        return self._exit_space(conn.exit_lane, j, agent) >= agent.length + 3.0
