"""Building the town: :func:`build_town` and the builder that runs every step in order.

:class:`_TownBuilder` holds the shared state; each step lives in the module of its
concern (roads, lanes, junctions, pedestrian network, terrain, static layout and props)
as a mixin, and :meth:`_TownBuilder.build` runs them in a fixed order, so the random
stream is consumed in that order.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from dynocc.data.sim.town.curbs import CurbMixin
from dynocc.data.sim.town.junctions import JunctionMixin
from dynocc.data.sim.town.lane_graph import LaneGraphMixin
from dynocc.data.sim.town.params import TownParams
from dynocc.data.sim.town.pedestrian_network import PedestrianNetworkMixin
from dynocc.data.sim.town.props import StaticPropsMixin
from dynocc.data.sim.town.records import (
    Crosswalk,
    Junction,
    LaneSegment,
    PedestrianEdge,
    Road,
    Town,
)
from dynocc.data.sim.town.road_graph import RoadGraphMixin
from dynocc.data.sim.town.static_layout import StaticLayoutMixin
from dynocc.data.sim.town.terrain import TerrainMixin


@lru_cache(maxsize=2)
def build_town(params: TownParams, seed: int) -> Town:
    """Build (or fetch from a small cache) the town for ``params`` and ``seed``.

    Deterministic: all randomness comes from ``np.random.default_rng([seed, 0x7041])``.
    The returned town is shared between callers and must be treated as read-only.
    """
    params.validate()
    rng = np.random.default_rng([int(seed), 0x7041])
    builder = _TownBuilder(params, rng)
    return builder.build(int(seed))


class _TownBuilder(
    RoadGraphMixin,
    LaneGraphMixin,
    JunctionMixin,
    PedestrianNetworkMixin,
    TerrainMixin,
    CurbMixin,
    StaticLayoutMixin,
    StaticPropsMixin,
):
    def __init__(self, params: TownParams, rng: np.random.Generator):
        self.p = params
        self.rng = rng
        self.roads: list[Road] = []
        self.segments: list[LaneSegment] = []
        self.junctions: list[Junction] = []
        self.crosswalks: list[Crosswalk] = []
        self.ped_nodes: list[np.ndarray] = []
        self.ped_edges: list[PedestrianEdge] = []
        self.corner_nodes: dict[tuple[int, int], int] = {}  # (junction, corner) -> ped node
        self.corner_gaps: dict[tuple[int, int], float] = {}

    def build(self, seed: int) -> Town:
        self._build_roads()
        self._build_lanes()
        self._build_junctions()
        self._build_sidewalks()
        self._terrain()
        self._build_static()
        node_edges: list[list[tuple[int, int]]] = [[] for _ in self.ped_nodes]
        for edge in self.ped_edges:
            node_edges[edge.start_node].append((edge.index, +1))
            node_edges[edge.end_node].append((edge.index, -1))
        standing = np.array(self.standing, dtype=np.float64).reshape(-1, 3)
        return Town(
            params=self.p,
            seed=seed,
            heightfield=self.heightfield,
            terrain_shape=self.terrain_shape,
            bounds=self.bounds,
            roads=self.roads,
            segments=self.segments,
            junctions=self.junctions,
            crosswalks=self.crosswalks,
            ped_node_xy=np.array(self.ped_nodes),
            ped_edges=self.ped_edges,
            ped_node_edges=node_edges,
            standing_spots=standing,
            static_primitives=self.static_primitives,
            static_objects=self.static_objects,
            furniture_xy=np.array(self.furniture, dtype=np.float64).reshape(-1, 2),
        )
