"""Pedestrians of the simulated town.

Pedestrians walk the sidewalk network on the right half of the walkway, cross at
crosswalks when signals and vehicles allow, pause now and then, and a share of them stand
still in driveways. A pedestrian never steps into another pedestrian's or a vehicle's
box. World frame, metres, seconds, radians.
"""

from __future__ import annotations

import math

import numpy as np

from dynocc.data.sim.actors.collision import box_penetration
from dynocc.data.sim.actors.traffic import Traffic
from dynocc.data.sim.town import CONTROL_SIGNAL, SIGNAL_GREEN, Town

PED_LATERAL_RANGE_M = (0.4, 0.85)

PED_WALKING, PED_WAITING, PED_CROSSING, PED_PAUSED, PED_STANDING = range(5)


class Pedestrian:
    """A person: position ``x, y`` (m), ``heading`` (rad), actual speed ``v`` and desired
    walking speed ``v_des`` (m/s). Walkers follow ``edge`` of the pedestrian network in
    ``direction`` (+1 along the edge's path, -1 against it); ``u`` is the distance walked
    along it by the point they chase; ``lateral`` their offset to the right of travel."""

    __slots__ = (
        "track_id",
        "length",
        "width",
        "height",
        "x",
        "y",
        "heading",
        "v",
        "vx",
        "vy",
        "v_des",
        "state",
        "edge",
        "direction",
        "u",
        "lateral",
        "pending",
        "timer",
        "blocked_time",
        "wait_time",
    )


class Pedestrians:
    """Every pedestrian of the world."""

    def __init__(self, town: Town, config, rng: np.random.Generator, next_track_id: int):
        self.town = town
        self.rng = rng
        self.people: list[Pedestrian] = []
        self._step_xy: np.ndarray | None = None  # (P, 2) positions at the start of a step
        self._next_track_id = next_track_id
        n = config.num_pedestrians
        n_standing = min(
            int(round(config.standing_pedestrian_fraction * n)), len(town.standing_spots)
        )
        walk_edges = [e for e in town.ped_edges if e.crosswalk < 0]
        lengths = np.array([e.path.length for e in walk_edges])
        spots = rng.permutation(len(town.standing_spots))[:n_standing]
        for k in spots:
            x, y, heading = town.standing_spots[int(k)]
            person = self._new_person(rng)
            person.x, person.y, person.heading = float(x), float(y), float(heading)
            person.state = PED_STANDING
            person.v_des = 0.0
            self.people.append(person)
        for _ in range(n - n_standing):
            person = self._new_person(rng)
            for _attempt in range(200):
                edge = walk_edges[int(rng.choice(len(walk_edges), p=lengths / lengths.sum()))]
                person.edge = edge.index
                person.direction = 1 if rng.random() < 0.5 else -1
                person.u = float(rng.uniform(1.0, max(1.5, edge.path.length - 1.0)))
                person.x, person.y, person.heading = self._carrot(person)
                if not self._overlaps(
                    person,
                    person.x,
                    person.y,
                    person.heading,
                    np.zeros((0, 2)),
                    np.zeros(0),
                    np.zeros((0, 2)),
                    strict=True,
                ):
                    break
            person.state = PED_WALKING
            self.people.append(person)

    def _new_person(self, rng) -> Pedestrian:
        p = Pedestrian()
        p.track_id = self._next_track_id
        self._next_track_id += 1
        size = float(rng.uniform(0.5, 0.7))
        p.length = p.width = size
        p.height = float(np.clip(rng.normal(1.72, 0.08), 1.5, 1.95))
        speed = rng.normal(1.3, 0.25) if rng.random() < 0.9 else rng.uniform(0.5, 0.9)
        p.v_des = float(np.clip(speed, 0.5, 1.8))
        p.v = p.vx = p.vy = 0.0
        p.heading = 0.0
        p.edge = -1
        p.direction = 1
        p.u = 0.0
        p.lateral = float(rng.uniform(*PED_LATERAL_RANGE_M))
        p.pending = -1
        p.timer = 0.0
        p.blocked_time = 0.0
        p.wait_time = 0.0
        return p

    def _carrot(self, p: Pedestrian) -> tuple[float, float, float]:
        path = self.town.ped_edges[p.edge].path
        s = p.u if p.direction > 0 else path.length - p.u
        x, y, dx, dy = path.pose_at(min(max(s, 0.0), path.length))
        dx, dy = dx * p.direction, dy * p.direction
        return x + p.lateral * dy, y - p.lateral * dx, math.atan2(dy, dx)

    def crossing(self) -> set[int]:
        """Crosswalks with a pedestrian on them (or about to step on)."""
        return {
            self.town.ped_edges[p.edge].crosswalk for p in self.people if p.state == PED_CROSSING
        }

    def _overlaps(
        self, me: Pedestrian, x, y, heading, v_centers, v_yaws, v_halves, strict=False
    ) -> bool:
        """Whether moving ``me`` to ``(x, y, heading)`` would make any overlap (with a small
        margin) with another pedestrian or a vehicle appear or get deeper (``strict``: any
        overlap at all)."""
        # Candidates from the positions at the start of the step (nobody walks 1 m in one
        # step), then the exact test on the current positions, in the same order as before.
        xy = self._step_xy
        if xy is None or len(xy) != len(self.people):
            pool = self.people
        else:
            near = np.flatnonzero((np.abs(xy[:, 0] - x) < 2.5) & (np.abs(xy[:, 1] - y) < 2.5))
            pool = [self.people[i] for i in near]
        others = [q for q in pool if q is not me and abs(q.x - x) < 1.5 and abs(q.y - y) < 1.5]
        centers = [(q.x, q.y) for q in others]
        yaws = [q.heading for q in others]
        halves = [(q.length / 2, q.width / 2) for q in others]
        half = np.array([me.length / 2 + 0.02, me.width / 2 + 0.02])
        if len(v_centers):
            near = (np.abs(v_centers[:, 0] - x) < 8.0) & (np.abs(v_centers[:, 1] - y) < 8.0)
            centers += v_centers[near].tolist()
            yaws += v_yaws[near].tolist()
            halves += (v_halves[near] + 0.15).tolist()
        if not centers:
            return False
        centers = np.array(centers)
        yaws = np.array(yaws)
        halves = np.array(halves)
        # Boxes whose bounding circles are apart cannot overlap: skip the exact test then.
        reach = math.hypot(half[0], half[1]) + np.hypot(halves[:, 0], halves[:, 1])
        if not np.any((centers[:, 0] - x) ** 2 + (centers[:, 1] - y) ** 2 < reach**2):
            return False
        depth = box_penetration(np.array([x, y]), heading, half, centers, yaws, halves)
        if not np.any(depth > 0.0):
            return False
        if strict:
            return True
        now = box_penetration(np.array([me.x, me.y]), me.heading, half, centers, yaws, halves)
        return bool(np.any((depth > 0.0) & (depth > now + 1e-9)))

    def _may_cross(self, p: Pedestrian, crosswalk: int, time_s: float, traffic: Traffic) -> bool:
        cw = self.town.crosswalks[crosswalk]
        junction = self.town.junctions[cw.junction]
        if junction.control == CONTROL_SIGNAL:
            state, green_left = junction.signal_state(cw.walk_phase, time_s)
            if state != SIGNAL_GREEN or green_left < cw.road_width_m / p.v_des + 1.0:
                return False
        return (
            crosswalk not in traffic.reserved_crosswalks
            and crosswalk not in traffic.imminent_crosswalks
        )

    def _choose_next_edge(self, p: Pedestrian, node: int, came_from: int) -> tuple[int, int]:
        options = [(e, d) for e, d in self.town.ped_node_edges[node] if e != came_from]
        if not options:
            options = self.town.ped_node_edges[node]
        weights = np.array(
            [0.6 if self.town.ped_edges[e].crosswalk >= 0 else 1.0 for e, _ in options]
        )
        k = int(self.rng.choice(len(options), p=weights / weights.sum()))
        return options[k]

    def step(self, dt: float, time_s: float, traffic: Traffic, v_centers, v_yaws, v_halves) -> None:
        """Advance every pedestrian by ``dt``; ``v_*``: boxes of the lane agents (to avoid)."""
        rng = self.rng
        edges = self.town.ped_edges
        self._step_xy = np.array([(q.x, q.y) for q in self.people], np.float64).reshape(-1, 2)
        for p in self.people:
            x0, y0 = p.x, p.y
            if p.state == PED_STANDING:
                p.v = p.vx = p.vy = 0.0
                continue
            if p.state == PED_PAUSED:
                p.timer -= dt
                if p.timer <= 0.0:
                    p.state = PED_WALKING
                p.v = p.vx = p.vy = 0.0
                continue
            if p.state == PED_WAITING:
                p.wait_time += dt
                if self._may_cross(p, p.pending, time_s, traffic):
                    cw_edge = edges[self.town.crosswalks[p.pending].edge]
                    node = edges[p.edge].end_node if p.direction > 0 else edges[p.edge].start_node
                    p.edge = cw_edge.index
                    p.direction = 1 if cw_edge.start_node == node else -1
                    p.u = 0.0
                    p.state = PED_CROSSING
                    p.pending = -1
                elif p.wait_time > 80.0:
                    # Give up on this crossing and walk on along the sidewalk.
                    node = edges[p.edge].end_node if p.direction > 0 else edges[p.edge].start_node
                    options = [
                        (e, d) for e, d in self.town.ped_node_edges[node] if edges[e].crosswalk < 0
                    ]
                    options = options or self.town.ped_node_edges[node]
                    e, d = options[int(rng.integers(len(options)))]
                    p.edge, p.direction, p.u = e, d, 0.0
                    p.state = PED_WALKING
                    p.pending = -1
                else:
                    p.v = p.vx = p.vy = 0.0
                    continue
            # Advance the chased point, switching edges at the nodes.
            cx, cy, _ = self._carrot(p)
            if math.hypot(cx - p.x, cy - p.y) < 1.0:
                p.u += p.v_des * dt
            edge = edges[p.edge]
            if p.u >= edge.path.length:
                node = edge.end_node if p.direction > 0 else edge.start_node
                overflow = p.u - edge.path.length
                nxt, d = self._choose_next_edge(p, node, edge.index)
                if p.state == PED_CROSSING:
                    p.state = PED_WALKING
                if edges[nxt].crosswalk >= 0 and p.state == PED_WALKING:
                    p.state = PED_WAITING
                    p.pending = edges[nxt].crosswalk
                    p.wait_time = 0.0
                    p.u = edge.path.length
                else:
                    p.edge, p.direction, p.u = nxt, d, overflow
            cx, cy, _ = self._carrot(p)
            # Step towards it unless that would touch someone.
            dx, dy = cx - p.x, cy - p.y
            dist = math.hypot(dx, dy)
            step_len = min(p.v_des * dt, dist)
            moved = False
            if step_len > 1e-4:
                ux, uy = dx / dist, dy / dist
                # Straight at the target (turning to face it); after a while blocked, side
                # steps, to the right first so two people facing each other pass, without
                # turning the body (which could touch the other).
                candidates = [(0.0, False), (0.0, True)]
                if p.blocked_time > 1.0:
                    candidates += [(turn, True) for turn in (-0.6, -1.2, -1.8, 0.6, 1.2, 1.8)]
                for turn, keep_heading in candidates:
                    c, s = math.cos(turn), math.sin(turn)
                    mx, my = c * ux - s * uy, s * ux + c * uy
                    nx_, ny_ = p.x + step_len * mx, p.y + step_len * my
                    heading = p.heading if keep_heading else math.atan2(my, mx)
                    if not self._overlaps(p, nx_, ny_, heading, v_centers, v_yaws, v_halves):
                        p.x, p.y, p.heading = nx_, ny_, heading
                        moved = True
                        break
                p.blocked_time = 0.0 if moved else p.blocked_time + dt
            else:
                p.blocked_time = 0.0
            p.vx, p.vy = (p.x - x0) / dt, (p.y - y0) / dt
            p.v = math.hypot(p.vx, p.vy)
            if p.state == PED_WALKING and rng.random() < 0.01 * dt:
                p.state = PED_PAUSED
                p.timer = float(rng.uniform(2.0, 10.0))
