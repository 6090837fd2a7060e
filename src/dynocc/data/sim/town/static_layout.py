"""Town-builder step: where the static structures go.

A building on every right-angled junction corner; building lines filled with lots
(buildings with a mix of setbacks, front-yard fences and hedges, walls, trees, standing
spots for idle pedestrians; clutter against the facades on the building line,
:mod:`~dynocc.data.sim.town.facade_clutter`; denser along the avenues) on a coarse
occupancy grid so nothing overlaps, also across the far side of T junctions and round
the curves; a ring of buildings round each turning circle; street trees, street lights
and street furniture (:mod:`~dynocc.data.sim.town.furniture`) on the curb side of the
sidewalks; trees, a hedge, lights and nose posts on the avenues' medians; signs and
traffic lights at the junction approaches. World frame, metres.
"""

from __future__ import annotations

import math

import numpy as np

from dynocc.data.sim.scene import SceneObject
from dynocc.data.sim.town.facade_clutter import FacadeClutterMixin
from dynocc.data.sim.town.furniture import FurnitureMixin
from dynocc.data.sim.town.polyline import _rot90
from dynocc.data.sim.town.records import CONTROL_SIGNAL


def straight_runs(directions: np.ndarray) -> list[tuple[int, int]]:
    """``(first, last)`` piece indices of the runs of equal direction of a polyline
    (``directions``: ``(P, 2)`` unit vectors of its pieces)."""
    runs = []
    first = 0
    for k in range(1, len(directions) + 1):
        if k == len(directions) or float(directions[k] @ directions[first]) < 0.9999:
            runs.append((first, k - 1))
            first = k
    return runs


FURNITURE_INSET_M = 0.3  # curb to the poles and street trees on the sidewalk
SIGN_INSET_M = 0.45  # curb to the junction signs and signal poles (a plate is 0.75 m wide)
LOT_SPACING_M = 0.55  # between neighbouring lots (just over one 0.5 m occupancy cell)


class StaticLayoutMixin(FurnitureMixin, FacadeClutterMixin):
    """Places every static structure (see the module docstring); sets
    ``static_primitives``, ``static_objects``, ``standing`` and ``furniture``."""

    def _init_occupancy(self):
        """Coarse (0.5 m) grid of cells already taken: roads, sidewalks, placed structures."""
        res = 0.5
        xmin, ymin, xmax, ymax = self.bounds
        nx = int((xmax - xmin) / res)
        ny = int((ymax - ymin) / res)
        fine_res = self.p.heightfield_resolution_m
        ci = np.clip(
            ((xmin + res * (np.arange(nx) + 0.5)) - xmin) / fine_res, 0, self.road_dist.shape[0] - 1
        )
        cj = np.clip(
            ((ymin + res * (np.arange(ny) + 0.5)) - ymin) / fine_res, 0, self.road_dist.shape[1] - 1
        )
        sampled = self.road_dist[
            np.round(ci).astype(int)[:, None], np.round(cj).astype(int)[None, :]
        ]
        limit = self.p.half_road_width_m + self.p.sidewalk_width_m - 0.3
        self.occupied = sampled < limit
        self.occ_res = res
        self.occ_origin = np.array([xmin, ymin])
        del self.road_dist

    def _footprint_cells(self, centre, yaw, length, width):
        step = 0.35
        u = np.arange(-length / 2 + 0.05, length / 2, step)
        v = np.arange(-width / 2 + 0.05, width / 2, step)
        if len(u) == 0:
            u = np.array([0.0])
        if len(v) == 0:
            v = np.array([0.0])
        uu, vv = np.meshgrid(
            np.append(u, length / 2 - 0.05), np.append(v, width / 2 - 0.05), indexing="ij"
        )
        c, s = math.cos(yaw), math.sin(yaw)
        x = centre[0] + c * uu - s * vv
        y = centre[1] + s * uu + c * vv
        i = np.floor((x - self.occ_origin[0]) / self.occ_res).astype(int).ravel()
        j = np.floor((y - self.occ_origin[1]) / self.occ_res).astype(int).ravel()
        return i, j

    def _try_occupy(self, centre, yaw, length, width) -> bool:
        i, j = self._footprint_cells(centre, yaw, length, width)
        nx, ny = self.occupied.shape
        if i.min() < 0 or j.min() < 0 or i.max() >= nx or j.max() >= ny:
            return False
        if self.occupied[i, j].any():
            return False
        self.occupied[i, j] = True
        return True

    def _frontage(self, origin, along, outward, length, dense: bool = False):
        """Fill one road side's building line (from ``origin`` along ``along``) with lots;
        ``dense`` (an avenue's frontage): more buildings, more of them flush with the
        sidewalk, fewer gaps between lots."""
        rng = self.rng
        building_share, flush_share, gap_share = (0.95, 0.85, 0.04) if dense else (0.9, 0.7, 0.08)
        yaw = math.atan2(along[1], along[0])
        pos = float(rng.uniform(0.0, 1.5))
        while pos < length - 4.0:
            r = rng.random()
            width = float(rng.uniform(6.0, 22.0))
            width = min(width, length - pos)
            if width < 4.0:
                break
            front = origin + (pos + width / 2) * along
            if r < building_share:
                depth = float(rng.uniform(8.0, 18.0))
                h = rng.random()
                height = float(
                    rng.uniform(4.0, 9.0)
                    if h < 0.5
                    else rng.uniform(9.0, 16.0)
                    if h < 0.85
                    else rng.uniform(16.0, 30.0)
                )
                u = rng.random()
                setback = (
                    0.0
                    if u < flush_share
                    else float(rng.uniform(0.4, 2.0))
                    if u < 0.92
                    else float(rng.uniform(2.5, 6.0))
                )
                placed_width = None
                for w, d in ((width, depth), (width, 0.6 * depth), (0.5 * width, depth)):
                    if w < 4.0:
                        continue
                    centre = origin + (pos + w / 2) * along + (setback + d / 2) * outward
                    if self._try_occupy(centre, yaw, w, d):
                        self._box("building", centre, yaw, w, d, height)
                        placed_width = w
                        if setback < 0.4:
                            wall_start = origin + pos * along + setback * outward
                            self._facade_clutter(wall_start, along, outward, w)
                        break
                if placed_width is None:
                    pos += 1.5  # blocked (a corner building, a driveway): slide along and retry
                    continue
                width = placed_width
                front = origin + (pos + width / 2) * along
                boundary = rng.random()  # what marks the front yard off the sidewalk
                if setback >= 0.4 and (boundary < 0.45 or setback < 1.5):
                    fence_c = front + 0.2 * outward
                    low_wall = boundary > 0.25
                    depth = 0.25 if low_wall else 0.08
                    if self._try_occupy(fence_c, yaw, width * 0.95, 0.1):
                        self._box(
                            "wall" if low_wall else "fence",
                            fence_c,
                            yaw,
                            width * 0.95,
                            depth,
                            float(rng.uniform(0.5, 1.0) if low_wall else rng.uniform(1.0, 1.8)),
                        )
                elif setback >= 1.5:
                    hedge_c = front + 0.6 * outward
                    if self._try_occupy(hedge_c, yaw, width * 0.9, 0.9):
                        self._box(
                            "hedge", hedge_c, yaw, width * 0.9, 0.9, float(rng.uniform(0.8, 1.4))
                        )
            elif r < building_share + 0.04:
                centre = front + 0.2 * outward
                if self._try_occupy(centre, yaw, width, 0.3):
                    self._box("wall", centre, yaw, width, 0.3, float(rng.uniform(1.4, 2.6)))
                    tree_xy = front + float(rng.uniform(3.0, 6.0)) * outward
                    if rng.random() < 0.6 and self._try_occupy(tree_xy, 0.0, 0.8, 0.8):
                        self._tree(tree_xy)
            elif r < building_share + 0.08:
                hedge_w = float(rng.uniform(0.7, 1.2))
                centre = front + (0.2 + hedge_w / 2) * outward
                if self._try_occupy(centre, yaw, width, hedge_w):
                    self._box("hedge", centre, yaw, width, hedge_w, float(rng.uniform(0.7, 1.5)))
            else:
                tree_xy = front + float(rng.uniform(2.0, 5.0)) * outward
                if self._try_occupy(tree_xy, 0.0, 0.8, 0.8):
                    self._tree(tree_xy)
            pos += width + LOT_SPACING_M
            if rng.random() < gap_share:
                gap = float(rng.uniform(1.0, 7.0))
                spot = origin + (pos + gap / 2) * along + 1.2 * outward
                if gap >= 3.0 and self._try_occupy(spot, yaw, 1.0, 1.0):
                    self.standing.append(
                        (spot[0], spot[1], yaw + math.pi / 2 * (1 if rng.random() < 0.5 else -1))
                    )
                pos += gap

    def _median_planting(self, road) -> None:
        """An avenue's median: street trees (5-7 m apart, slightly smaller crowns) standing in
        a low hedge (0.5-0.9 m), both from 2.5 m past one stop line to 2.5 m before the next,
        with a double-armed street light every 4 to 5 trees, midway between two of them;
        at each nose, a keep-right sign post and a bollard in front of it."""
        rng = self.rng
        line = road.centreline
        setbacks = (
            self.junctions[road.start_junction].stop_setback_m,
            self.junctions[road.end_junction].stop_setback_m,
        )
        start = setbacks[0] + 2.5
        stop = line.length - setbacks[1] - 2.5
        d = line.directions[0]
        left = _rot90(d)
        yaw = math.atan2(d[1], d[0])
        if stop > start:
            hedge_len = stop - start
            centre = line.points_at(np.array([0.5 * (start + stop)]))[0]
            width = road.median_width_m - 0.8
            self._box("hedge", centre, yaw, hedge_len, width, float(rng.uniform(0.5, 0.9)))
        a = start + float(rng.uniform(0.0, 3.0))
        trees_to_light = int(rng.integers(1, 4))
        while a < stop:
            xy = line.points_at(np.array([a]))[0]
            self._tree(xy, crown_scale=0.85)
            self.furniture.append(xy)
            step = float(rng.uniform(5.0, 7.0))
            trees_to_light -= 1
            if trees_to_light == 0 and a + step < stop:
                light_xy = line.points_at(np.array([a + 0.5 * step]))[0]
                self._street_light(light_xy, left)
                self._street_light(light_xy, -left, pole=False)
                self.furniture.append(light_xy)
                trees_to_light = int(rng.integers(4, 6))
            a += step
        for nose_s, facing in ((setbacks[0] + 0.9, -d), (line.length - setbacks[1] - 0.9, d)):
            nose = line.points_at(np.array([nose_s]))[0]
            self._furniture_item("sign_post", nose - 0.4 * facing, left, facing)
            self._furniture_item("bollard", nose, left, facing)
            self.furniture.append(nose)

    def _corner_buildings(self, junction) -> None:
        """A building on each right-angled corner of a junction, against both building lines
        (each road's building line lies ``half_width_m + sidewalk_width_m`` from its centre)."""
        rng = self.rng
        dirs = [np.asarray(arm.direction, float) for arm in junction.arms]
        lines = [
            self.roads[arm.road].half_width_m + self.p.sidewalk_width_m for arm in junction.arms
        ]
        angles = [math.atan2(d[1], d[0]) for d in dirs]
        order = np.argsort(angles)
        for k in range(len(order)):
            ka, kb = order[k], order[(k + 1) % len(order)]
            a, b = dirs[ka], dirs[kb]
            turn = (angles[kb] - angles[ka]) % (2 * math.pi)
            if not 0.4 * math.pi < turn < 0.6 * math.pi or rng.random() < 0.05:
                continue
            corner = junction.position + lines[kb] * a + lines[ka] * b
            yaw = math.atan2(a[1], a[0])
            height = float(rng.uniform(6.0, 22.0))
            for scale in (1.0, 0.7, 0.5):
                w = scale * float(rng.uniform(10.0, 18.0))
                d = scale * float(rng.uniform(10.0, 18.0))
                centre = corner + 0.5 * w * a + 0.5 * d * b
                if self._try_occupy(centre, yaw, w, d):
                    self._box("building", centre, yaw, w, d, height)
                    break

    def _across_the_stem(self, junction) -> None:
        """At a T junction, the building line and the street trees opposite the stem run on
        through the junction (no road leaves on that side)."""
        dirs = [np.asarray(arm.direction, float) for arm in junction.arms]
        if len(dirs) != 3:
            return
        for k in range(3):
            a, b = dirs[(k + 1) % 3], dirs[(k + 2) % 3]
            if float(a @ b) < -0.99:  # arms k+1 and k+2 are the through road
                stem = dirs[k]
                through = (junction.arms[(k + 1) % 3].road, junction.arms[(k + 2) % 3].road)
                break
        else:
            return
        hw = max(self.roads[r].half_width_m for r in through)
        dense = any(self.roads[r].median_width_m > 0.0 for r in through)
        along = _rot90(stem)  # the far side's outward direction (-stem) is left of it
        reach = junction.stop_setback_m - 1.0  # where the through roads' own frontage stops
        building_line = hw + self.p.sidewalk_width_m
        origin = junction.position - building_line * stem - reach * along
        self._frontage(origin, along, -stem, 2.0 * reach, dense)
        a = -reach + 1.5 + float(self.rng.uniform(0.0, 2.0))
        while a < reach - 1.5:
            xy = junction.position - (hw + FURNITURE_INSET_M) * stem + a * along
            self._tree(xy)
            self.furniture.append(xy)
            a += float(self.rng.uniform(4.0, 6.5))

    def _curve_frontage(self, road, side: int, building_line: float) -> None:
        """Buildings (7-12 m wide, 8-14 m deep) along one side of a road's curves, where the
        straight-run frontage does not reach: front corners on the curved building line."""
        line = road.centreline
        curved = line.curvature() > 1e-3
        if not curved.any():
            return
        rng = self.rng
        edge = line.offset(side * building_line)
        scale = edge.length / line.length
        bends = np.flatnonzero(np.diff(np.concatenate([[0], curved.astype(np.int8), [0]])))
        for first, last in zip(bends[::2], bends[1::2] - 1):
            a = float(line.s[max(first - 1, 0)])
            stop = float(line.s[min(last + 1, len(line.s) - 1)])
            while a < stop:
                width = float(rng.uniform(7.0, 12.0))
                depth = float(rng.uniform(8.0, 14.0))
                ends = edge.points_at(np.array([a, a + width / scale]) * scale)
                along = ends[1] - ends[0]
                chord = float(np.hypot(along[0], along[1]))
                if chord < 4.0:
                    break
                along /= chord
                outward = side * _rot90(along)
                centre = 0.5 * (ends[0] + ends[1]) + (0.3 + 0.5 * depth) * outward
                yaw = math.atan2(along[1], along[0])
                if self._try_occupy(centre, yaw, chord, depth):
                    height = float(rng.uniform(5.0, 14.0))
                    self._box("building", centre, yaw, chord, depth, height)
                a += width / scale + LOT_SPACING_M

    def _dead_end_ring(self, road):
        """Buildings around a dead end's turning circle, all round but the entrance."""
        rng = self.rng
        centre = road.dead_end_centre
        entrance = road.centreline.points[-2] - centre
        entrance_angle = math.atan2(entrance[1], entrance[0])
        radius = self.p.dead_end_disc_radius_m + self.p.sidewalk_width_m
        angle = entrance_angle + 0.9
        while angle < entrance_angle + 2 * math.pi - 0.9:
            width = float(rng.uniform(7.0, 13.0))
            depth = float(rng.uniform(8.0, 14.0))
            step = width / radius
            mid = angle + 0.5 * step
            if mid + 0.5 * step > entrance_angle + 2 * math.pi - 0.9:
                break
            out = np.array([math.cos(mid), math.sin(mid)])
            box_centre = centre + (radius + 0.5 * depth + 0.3) * out
            yaw = mid + 0.5 * math.pi
            if self._try_occupy(box_centre, yaw, width, depth):
                self._box("building", box_centre, yaw, width, depth, float(rng.uniform(5.0, 14.0)))
            angle += step + float(rng.uniform(0.0, 0.08))

    def _build_static(self):
        p = self.p
        rng = self.rng
        self.static_objects: list[SceneObject] = []
        self.boxes = []
        self.cylinders = []
        self.spheres = []
        self.standing = []
        self.furniture = []
        self._init_occupancy()
        for junction in self.junctions:
            self._corner_buildings(junction)
            self._across_the_stem(junction)

        for road in self.roads:
            line = road.centreline
            ends_at_junction = road.end_junction >= 0
            building_line = road.half_width_m + p.sidewalk_width_m
            avenue = road.median_width_m > 0.0
            # Frontage and furniture keep clear of the widest crossing road's sidewalk.
            start_line = self.junctions[road.start_junction].stop_setback_m - 1.0
            end_line = (
                self.junctions[road.end_junction].stop_setback_m - 1.0 if ends_at_junction else 0.0
            )
            corner_clear = start_line + 2.0
            for side in (+1, -1):
                # Straight pieces of this side, away from junction corners.
                q = line.points
                s = line.s
                for i, k in straight_runs(line.directions):
                    piece_len = s[k + 1] - s[i]
                    if piece_len < 10.0:
                        continue
                    a0 = s[i] + (start_line if i == 0 else 0.0)
                    a1 = s[k + 1] - (end_line if (k == len(q) - 2 and ends_at_junction) else 0.0)
                    if k == len(q) - 2 and not ends_at_junction:
                        a1 = s[k + 1] - p.dead_end_disc_radius_m - p.sidewalk_width_m
                    if a1 - a0 < 6.0:
                        continue
                    d = line.directions[i]
                    normal = _rot90(d) * side
                    origin = q[i] + (a0 - s[i]) * d + building_line * normal
                    if side > 0:
                        self._frontage(origin, d, normal, a1 - a0, avenue)
                    else:
                        # Walk the right side in the opposite direction so "outward" is left of travel.
                        end = q[i] + (a1 - s[i]) * d + building_line * normal
                        self._frontage(end, -d, normal, a1 - a0, avenue)

                self._curve_frontage(road, side, building_line)

                # Street furniture on the curb side of the sidewalk.
                lights = rng.random() < 0.8 and (side > 0) == (road.index % 2 == 0)
                trees = rng.random() < 0.97
                far_clear = end_line + 2.0 if ends_at_junction else p.dead_end_disc_radius_m + 2.0
                usable = line.length - corner_clear - far_clear
                if usable < 5.0:
                    continue
                side_line = line.offset(side * (road.half_width_m + FURNITURE_INSET_M))
                scale = side_line.length / line.length
                if lights:
                    a = corner_clear + float(rng.uniform(2, 10))
                    while a < line.length - far_clear:
                        xy = side_line.points_at(np.array([a * scale]))[0]
                        tangent = side_line.tangents_at(np.array([a * scale]))[0]
                        self._street_light(xy, -side * _rot90(tangent))
                        self.furniture.append(xy)
                        a += float(rng.uniform(26, 36))
                if trees:
                    a = corner_clear + float(rng.uniform(2, 8))
                    while a < line.length - far_clear:
                        xy = side_line.points_at(np.array([a * scale]))[0]
                        if all(np.linalg.norm(xy - f) > 2.0 for f in self.furniture[-60:]):
                            self._tree(xy)
                            self.furniture.append(xy)
                        a += float(rng.uniform(3.5, 5.5) if avenue else rng.uniform(4.0, 6.5))
                self._street_furniture(
                    side_line, side, corner_clear, line.length - far_clear, scale, avenue
                )

        for road in self.roads:
            if road.dead_end_centre is not None:
                self._dead_end_ring(road)
            if road.median_width_m > 0.0:
                self._median_planting(road)

        # Signs and traffic lights at the junction approaches (right side of incoming traffic).
        for junction in self.junctions:
            for arm in junction.arms:
                u = arm.direction
                left = _rot90(u)
                hw = self.roads[arm.road].half_width_m
                xy = junction.position + (junction.stop_setback_m + 0.5) * u
                xy = xy + (hw + SIGN_INSET_M) * left
                if junction.control == CONTROL_SIGNAL:
                    # The head hangs over the innermost lane.
                    reach = (
                        hw
                        - 0.5 * self.roads[arm.road].median_width_m
                        - 0.5 * self.roads[arm.road].lane_width_m
                        + SIGN_INSET_M
                    )
                    self._traffic_light(xy, u, -left, reach)
                    self.furniture.append(xy)
                elif arm.stop_sign:
                    self._stop_sign(xy, u)
                    self.furniture.append(xy)

        self.static_primitives = self._primitives()
