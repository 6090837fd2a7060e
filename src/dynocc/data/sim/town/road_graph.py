"""Town-builder step: the road network.

The road network is a grid of ``blocks_x x blocks_y`` blocks whose road centrelines lie
at multiples of ``block_size_m`` (world frame: x east, y north, metres); grid corners
become curved roads (fillets), a few interior links are removed (so some interior
junctions are T junctions; the avenue lines, the middle grid line of each axis, keep all
their links) and a few dead-end stubs with a turning circle (cul-de-sac)
branch off the outer ring.
"""

from __future__ import annotations

import numpy as np

from dynocc.data.sim.town.polyline import Polyline, filleted_polyline
from dynocc.data.sim.town.records import CONTROL_ALL_STOP, Junction, Road


class RoadGraphMixin:
    """Builds ``roads`` and the (not yet controlled) ``junctions`` from the block grid."""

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

        avenue_x, avenue_y = self._avenue_lines()

        candidates = sorted(
            {
                tuple(sorted((a, b)))
                for a in nodes
                for b in adjacency[a]
                if interior(a)
                and interior(b)
                and not (a[0] == b[0] == avenue_x or a[1] == b[1] == avenue_y)
            }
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

    def _avenue_lines(self) -> tuple[int, int]:
        """Grid indices of the avenue lines: the vertical line ``x = i * block_size_m`` (an
        avenue all along) and the horizontal line ``y = j * block_size_m`` (an avenue where it
        does not meet the vertical one) in the middle of the grid."""
        return self.p.blocks_x // 2, self.p.blocks_y // 2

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
                road = Road(
                    len(self.roads), centreline, junction_id[chain[0]], junction_id[chain[-1]]
                )
                avenue_x, avenue_y = self._avenue_lines()
                # The vertical avenue runs the whole grid; the horizontal one only the
                # blocks that do not meet it (no avenue crosses another).
                vertical = all(c[0] == avenue_x for c in chain)
                horizontal = all(c[1] == avenue_y and c[0] != avenue_x for c in chain)
                if vertical or horizontal:
                    road.lanes_per_direction = p.avenue_lanes_per_direction
                    road.median_width_m = p.avenue_median_width_m
                    road.lane_width_m = p.avenue_lane_width_m
                    road.half_width_m = p.avenue_half_width_m
                else:
                    road.lanes_per_direction = p.lanes_per_direction
                    road.lane_width_m = p.lane_width_m
                    road.half_width_m = p.half_road_width_m
                self.roads.append(road)
        for n, direction in stubs.items():
            start = self._node_xy(n)
            end = start + p.dead_end_length_m * direction
            road = Road(len(self.roads), Polyline(np.array([start, end])), junction_id[n], -1, end)
            road.lanes_per_direction = p.lanes_per_direction
            road.lane_width_m = p.lane_width_m
            road.half_width_m = p.half_road_width_m
            self.roads.append(road)
