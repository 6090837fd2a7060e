"""Town-builder step: the lanes of every road and the U-turn loops of the cul-de-sacs.

Lane centrelines are offset to the right of the road centreline (traffic drives on the
right), trimmed at the stop lines, widened in curves and annotated with curve speed
limits and parking stretches. Metres, m/s.
"""

from __future__ import annotations

import math

import numpy as np

from dynocc.data.sim.town.polyline import Polyline, _rot90, _smoothstep
from dynocc.data.sim.town.records import LaneSegment

CURVE_WIDENING_M = 0.6


class LaneGraphMixin:
    """Adds the ``"lane"`` and ``"loop"`` segments of the lane graph."""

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

    def _parking_stretches(
        self, line: Polyline, end_margin_m: float, start_margin_m: float = 6.0
    ) -> list[tuple[float, float]]:
        """Straight stretches of a curb lane, away from junctions (``start_margin_m`` after
        the lane's start, ``end_margin_m`` before its end) and curves."""
        kappa = line.curvature()
        bends = [float(line.s[i]) for i in range(1, len(kappa) - 1) if kappa[i] > 1e-3]
        breaks = [0.0] + bends + [line.length]
        stretches = []
        for a, b in zip(breaks[:-1], breaks[1:]):
            a0 = a + (5.0 if a > 0 else start_margin_m)  # long vehicles turning in swing wide
            b0 = b - (5.0 if b < line.length else end_margin_m)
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
        loop_join = 10.0  # metres before a turning-circle centre where a lane meets the loop
        # Stop lines clear the widest road's sidewalk at every junction.
        for road in self.roads:
            for j in (road.start_junction, road.end_junction):
                if j >= 0:
                    junction = self.junctions[j]
                    junction.stop_setback_m = max(
                        junction.stop_setback_m, road.half_width_m + p.sidewalk_width_m + 1.0
                    )
        for road in self.roads:
            nl = road.lanes_per_direction
            inner = 0.5 * road.median_width_m
            lane_w = road.lane_width_m
            for forward in (True, False):
                line = road.centreline if forward else road.centreline.reversed()
                if road.end_junction < 0:
                    from_j = road.start_junction if forward else -1
                    to_j = -1 if forward else road.start_junction
                else:
                    from_j = road.start_junction if forward else road.end_junction
                    to_j = road.end_junction if forward else road.start_junction
                start_setback = self.junctions[from_j].stop_setback_m if from_j >= 0 else loop_join
                # Out of a junction with an avenue, long vehicles finish their turn later.
                wide = from_j >= 0 and start_setback > p.stop_setback_m + 0.01
                start_margin = 9.0 if wide else 6.0
                end_setback = self.junctions[to_j].stop_setback_m if to_j >= 0 else loop_join
                ids = []
                widen = self._curve_widening(line)
                for k in range(nl):
                    lane_line = line.offset(-inner - (k + 0.5) * lane_w - widen)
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
                        parking=self._parking_stretches(
                            lane_line, 4.0 if to_j >= 0 else 12.0, start_margin
                        )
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
                kind="loop",
                centreline=loop_line,
                road=road.index,
                speed_zones=self._speed_zones(loop_line),
            )
            inbound = road.forward_lanes[0]
            outbound = road.backward_lanes[0]
            self.segments[inbound].successors.append(loop.index)
            loop.successors.append(outbound)
