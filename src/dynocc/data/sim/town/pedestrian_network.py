"""Town-builder step: the pedestrian network (corner nodes, crosswalks, sidewalk edges).

Pedestrian paths run along the sidewalks, 0.55 sidewalk widths beyond the curb, around every block and around the turning circles; crosswalks join the
corners of a junction over its arms. World frame, metres.
"""

from __future__ import annotations

import math

import numpy as np

from dynocc.data.sim.town.polyline import Polyline, _rot90
from dynocc.data.sim.town.records import Crosswalk, PedestrianEdge


class PedestrianNetworkMixin:
    """Adds ``ped_nodes``, ``ped_edges`` and ``crosswalks``."""

    def _add_ped_node(self, xy: np.ndarray) -> int:
        self.ped_nodes.append(np.asarray(xy, dtype=np.float64))
        return len(self.ped_nodes) - 1

    def _add_ped_edge(self, points: np.ndarray, a: int, b: int, crosswalk: int = -1) -> int:
        edge = PedestrianEdge(len(self.ped_edges), Polyline(points), a, b, crosswalk)
        self.ped_edges.append(edge)
        return edge.index

    def _walk_offset(self, road: int) -> float:
        """Road centreline to the pedestrian path on its sidewalks (metres)."""
        return self.roads[road].half_width_m + (
            self.p.pedestrian_offset_m - self.p.half_road_width_m
        )

    def _build_pedestrian_corners(self):
        """Corner nodes of every junction and the crosswalks over its arms."""
        for junction in self.junctions:
            arms = junction.arms
            n = len(arms)
            for k in range(n):
                u1 = arms[k].direction
                u2 = arms[(k + 1) % n].direction
                c1 = self._walk_offset(arms[k].road)
                c2 = self._walk_offset(arms[(k + 1) % n].road)
                gap = (math.atan2(u2[1], u2[0]) - math.atan2(u1[1], u1[0])) % (2 * math.pi)
                if abs(gap - math.pi / 2) < 0.1:
                    # Where the path beside arm k (c1 left of it) meets the one beside arm k + 1.
                    xy = junction.position + c2 * u1 + c1 * u2
                else:
                    xy = junction.position + c1 * _rot90(u1)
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
                edge = self._add_ped_edge(
                    np.array([self.ped_nodes[a], self.ped_nodes[b]]), a, b, cw_index
                )
                self.crosswalks.append(
                    Crosswalk(
                        cw_index,
                        junction.index,
                        k,
                        edge,
                        walk_phase=1 - arms[k].phase,
                        road_width_m=2.0 * self.roads[arms[k].road].half_width_m,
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

    def _corner_trim(self, junction: int, corner: int, arm: int) -> float:
        """Junction centre to a corner node, along the path beside ``arm`` (one of the two
        arms the corner lies between): the other arm's path offset over tan(gap / 2)."""
        arms = self.junctions[junction].arms
        other = (corner + 1) % len(arms) if arm == corner else corner
        gap = self.corner_gaps[(junction, corner)]
        return self._walk_offset(arms[other].road) / math.tan(gap / 2)

    def _build_sidewalks(self):
        for road in self.roads:
            c = self._walk_offset(road.index)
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
                    path = path.trimmed(
                        self._corner_trim(ja, corner_a, ka),
                        path.length - self._corner_trim(jb, corner_b, kb),
                    )
                    self._add_ped_edge(
                        path.points,
                        self.corner_nodes[(ja, corner_a)],
                        self.corner_nodes[(jb, corner_b)],
                    )
            else:
                # Right side out to the turning circle, around it, and back on the left side.
                d = line.directions[0]
                left = _rot90(d)
                centre = road.dead_end_centre
                ring = self.p.dead_end_disc_radius_m + 0.55 * self.p.sidewalk_width_m
                along_join = line.length - math.sqrt(ring**2 - c**2)
                t_right = self._corner_trim(ja, (ka - 1) % na, ka)
                t_left = self._corner_trim(ja, ka, ka)
                start = self.junctions[ja].position
                phi0 = math.atan2(-c, along_join - line.length)  # in (-pi, -pi/2)
                phis = np.linspace(phi0, -phi0, 80)
                ring_pts = centre + ring * (
                    np.cos(phis)[:, None] * d + np.sin(phis)[:, None] * left
                )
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
