"""Town-builder step: junction control and the movements (connectors) through junctions.

Every junction gets its arms, a control (traffic signal, all-way stop or priority road),
connector segments for the allowed turns with their priority ranks, and the movement
conflict matrices. Metres, seconds.
"""

from __future__ import annotations

import math

import numpy as np

from dynocc.data.sim.town.polyline import Polyline, filleted_polyline
from dynocc.data.sim.town.records import (
    CONTROL_ALL_STOP,
    CONTROL_PRIORITY,
    CONTROL_SIGNAL,
    TURN_LEFT,
    TURN_RIGHT,
    TURN_STRAIGHT,
    Arm,
    Junction,
)

CONFLICT_M = 3.2  # movements whose centrelines come closer than this conflict
BIG_VEHICLE_CONFLICT_M = 4.5


class JunctionMixin:
    """Fills the junctions' arms, control and movements; adds the ``"connector"`` segments."""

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
            junction.arms.sort(
                key=lambda a: math.atan2(a.direction[1], a.direction[0]) % (2 * math.pi)
            )
            for arm in junction.arms:
                arm.phase = 0 if abs(arm.direction[0]) > 0.5 else 1
            n_arms = len(junction.arms)
            if n_arms == 4:
                if self.rng.random() < p.signal_probability:
                    junction.control = CONTROL_SIGNAL
                    junction.green_s = (
                        float(self.rng.uniform(12, 20)),
                        float(self.rng.uniform(12, 20)),
                    )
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
        rank_of = {}
        for ai, arm_in in enumerate(junction.arms):
            nl = len(arm_in.incoming)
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
                # Left turns from the inner lane, right turns from the curb lane; straight on
                # only into a lane of the same index, so two lanes never merge into one.
                allowed = [
                    o
                    for o in options
                    if (o[1] == TURN_STRAIGHT and k < len(junction.arms[o[0]].outgoing))
                    or (o[1] != TURN_STRAIGHT and nl == 1)
                    or (o[1] == TURN_LEFT and k == 0)
                    or (o[1] == TURN_RIGHT and k == nl - 1)
                ]
                if not allowed:  # a curb lane whose road narrows ahead: it merges straight on
                    allowed = [o for o in options if o[1] == TURN_STRAIGHT] or options
                for ao, turn in allowed:
                    arm_out = junction.arms[ao]
                    nl_out = len(arm_out.outgoing)
                    k_out = k if turn == TURN_STRAIGHT else (0 if turn == TURN_LEFT else nl_out - 1)
                    k_out = min(k_out, nl_out - 1)
                    lane_out = arm_out.outgoing[k_out]
                    line = self._connector_line(
                        self.segments[lane_in].centreline, self.segments[lane_out].centreline
                    )
                    if junction.control == CONTROL_SIGNAL:
                        rank = 1 if turn == TURN_LEFT else 2
                    elif junction.control == CONTROL_PRIORITY:
                        rank = (2 if turn == TURN_LEFT else 3) if arm_in.major else 1
                    else:
                        rank = 1
                    crosswalks = tuple(c for c in (arm_in.crosswalk, arm_out.crosswalk) if c >= 0)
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
                dist = np.min(
                    np.linalg.norm(samples[a][:, None, :] - samples[b][None, :, :], axis=-1), axis=1
                )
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
