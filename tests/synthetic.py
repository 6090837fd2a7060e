"""Synthetic spinning-LiDAR sweeps with exact ground labels, for ground-removal tests and benchmarks.

Everything is in the vehicle frame (x forward, y left, z up, metres, origin on the ground below
the mid rear axle). The ego stands on a road along x; the terrain is an analytic heightfield:

* a plane of slope ``slope_xy`` (m/m) plus smooth bumps (``bump_amplitude_m`` over tens of
  metres and a few centimetres over a few metres), shifted so that ``h(0, 0) = 0``;
* raised sidewalks (``curb_height_m``, a true step) beside the x road (``|y| <= 5``) and a
  crossing road (``|x - 18| <= 5``), with buildings' walls behind the sidewalks.

Objects: cars (a body box with ground clearance on four wheel boxes that touch the ground),
a bus, pedestrians (vertical cylinders), poles and wall segments, all standing on the terrain.

The sensor is a 64-beam spinning LiDAR at ``(1.43, 0, 2.18)`` m with inclinations uniformly
spaced from -17.6 to +2.4 degrees; rays are intersected analytically with the objects and by
vectorised ray marching plus bisection with the terrain (so curb faces return points too).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SENSOR_XYZ_M = (1.43, 0.0, 2.18)
ROAD_HALF_WIDTH_M = 5.0
SIDEWALK_WIDTH_M = 3.0
CROSS_ROAD_X_M = 18.0

KIND_GROUND = 0
KIND_VEHICLE = 1
KIND_PEDESTRIAN = 2
KIND_POLE = 3
KIND_WALL = 4


@dataclass
class Terrain:
    """Analytic terrain ``z = h(x, y)`` in the vehicle frame, metres."""

    slope_xy: tuple[float, float] = (0.025, 0.01)
    bump_amplitude_m: float = 0.3
    small_bump_amplitude_m: float = 0.03
    curb_height_m: float = 0.15
    phase: tuple[float, float] = (0.3, 1.1)

    def _raw(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        h = self.slope_xy[0] * x + self.slope_xy[1] * y
        h = h + self.bump_amplitude_m * np.sin(x / 23.0 + self.phase[0]) * np.cos(
            y / 17.0 + self.phase[1]
        )
        h = h + self.small_bump_amplitude_m * np.sin(1.7 * x + 0.4) * np.sin(1.3 * y)
        on_road = (np.abs(y) <= ROAD_HALF_WIDTH_M) | (
            np.abs(x - CROSS_ROAD_X_M) <= ROAD_HALF_WIDTH_M
        )
        return h + np.where(on_road, 0.0, self.curb_height_m)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Terrain height at vehicle-frame ``(x, y)`` (equal shapes), metres; ``h(0, 0) = 0``."""
        return (
            self._raw(np.asarray(x, float), np.asarray(y, float))
            - self._raw(np.zeros(1), np.zeros(1))[0]
        )


@dataclass
class Scene:
    """Terrain plus solids. Boxes: rows ``(cx, cy, yaw, length, width, z_bottom, z_top, kind, id)``;
    cylinders: rows ``(cx, cy, radius, z_bottom, z_top, kind, id)`` (vehicle frame, metres)."""

    terrain: Terrain
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 9)))
    cylinders: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))


@dataclass
class Cloud:
    """One synthetic sweep.

    Attributes:
        points: ``(N, 3)`` float32 returns, vehicle frame, metres.
        is_ground: ``(N,)`` bool, True for terrain returns (road, curb faces, sidewalks).
        kind: ``(N,)`` int8, ``KIND_*`` of what was hit.
        object_id: ``(N,)`` int64, id of the solid hit, -1 for terrain.
        height_above_ground_m: ``(N,)`` float32, ``z - h(x, y)``.
    """

    points: np.ndarray
    is_ground: np.ndarray
    kind: np.ndarray
    object_id: np.ndarray
    height_above_ground_m: np.ndarray


def make_scene(
    rng: np.random.Generator,
    terrain: Terrain | None = None,
    num_moving_cars: int = 8,
    num_parked_cars: int = 10,
    num_pedestrians: int = 14,
    num_poles: int = 12,
) -> Scene:
    """A street scene around the ego: cars on the roads, parked cars at the curb, pedestrians
    on the sidewalks and road, poles on the sidewalks, walls behind the sidewalks."""
    terrain = terrain or Terrain()
    boxes: list[tuple] = []
    cylinders: list[tuple] = []
    next_id = 0

    def ground(x, y):
        return float(terrain.height(np.array([x]), np.array([y]))[0])

    def add_car(cx, cy, yaw, length=4.6, width=1.9, height=1.5, clearance=0.28):
        nonlocal next_id
        g = ground(cx, cy)
        boxes.append((cx, cy, yaw, length, width, g + clearance, g + height, KIND_VEHICLE, next_id))
        c, s = np.cos(yaw), np.sin(yaw)
        for along in (-0.32 * length, 0.32 * length):
            for across in (-0.5 * width + 0.15, 0.5 * width - 0.15):
                wx, wy = cx + c * along - s * across, cy + s * along + c * across
                gw = ground(wx, wy)
                boxes.append(
                    (
                        wx,
                        wy,
                        yaw,
                        0.68,
                        0.24,
                        gw - 0.05,
                        gw + clearance + 0.3,
                        KIND_VEHICLE,
                        next_id,
                    )
                )
        next_id += 1

    def clear_of_ego(x, y, margin):
        return not (-2.0 - margin < x < 5.5 + margin and abs(y) < 1.5 + margin)

    # Moving traffic on both roads, parked cars along the x road's curbs.
    count = 0
    while count < num_moving_cars:
        if rng.random() < 0.7:
            cx, cy, yaw = rng.uniform(-40, 40), rng.choice([-2.5, 2.5]), rng.normal(0, 0.05)
        else:
            cx, cy, yaw = (
                CROSS_ROAD_X_M + rng.choice([-2.5, 2.5]),
                rng.uniform(-40, 40),
                np.pi / 2 + rng.normal(0, 0.05),
            )
        if clear_of_ego(cx, cy, 3.0):
            add_car(cx, cy, yaw)
            count += 1
    add_car(-40.0, 2.5, 0.0, length=12.0, width=2.5, height=3.2, clearance=0.35)  # a bus
    for _ in range(num_parked_cars):
        cx = rng.uniform(-45, 45)
        if abs(cx - CROSS_ROAD_X_M) < 7.0:
            continue
        add_car(cx, rng.choice([-1, 1]) * (ROAD_HALF_WIDTH_M - 1.1), rng.normal(0, 0.03))

    for _ in range(num_pedestrians):
        if rng.random() < 0.75:
            x = rng.uniform(-40, 40)
            y = rng.choice([-1, 1]) * rng.uniform(
                ROAD_HALF_WIDTH_M + 0.5, ROAD_HALF_WIDTH_M + SIDEWALK_WIDTH_M - 0.4
            )
        else:
            x, y = rng.uniform(-30, 30), rng.uniform(-4, 4)
        if not clear_of_ego(x, y, 1.0):
            continue
        g = ground(x, y)
        cylinders.append((x, y, 0.25, g, g + rng.uniform(1.5, 1.9), KIND_PEDESTRIAN, next_id))
        next_id += 1
    for _ in range(num_poles):
        x = rng.uniform(-45, 45)
        y = rng.choice([-1, 1]) * (ROAD_HALF_WIDTH_M + 0.4)
        g = ground(x, y)
        cylinders.append((x, y, rng.uniform(0.08, 0.15), g - 0.1, g + 4.0, KIND_POLE, next_id))
        next_id += 1

    # Building walls behind the sidewalks, with gaps (driveways) between segments.
    wall_y = ROAD_HALF_WIDTH_M + SIDEWALK_WIDTH_M + 0.2
    for side in (-1, 1):
        x = -60.0
        while x < 60.0:
            length = rng.uniform(6, 18)
            cx = x + length / 2
            if abs(cx - CROSS_ROAD_X_M) > ROAD_HALF_WIDTH_M + SIDEWALK_WIDTH_M + length / 2:
                g = ground(cx, side * wall_y)
                boxes.append(
                    (cx, side * wall_y, 0.0, length, 0.3, g - 0.6, g + 3.5, KIND_WALL, next_id)
                )
                next_id += 1
            x += length + rng.uniform(1.5, 5.0)
    return Scene(
        terrain, np.array(boxes, float).reshape(-1, 9), np.array(cylinders, float).reshape(-1, 7)
    )


def _azimuth_columns(origin, center_xy, radius, column_azimuth):
    """Columns whose azimuth can see a solid of bounding radius ``radius`` at ``center_xy``."""
    dx, dy = center_xy[0] - origin[0], center_xy[1] - origin[1]
    distance = np.hypot(dx, dy)
    if distance <= radius + 1e-6:
        return np.arange(len(column_azimuth))
    half_width = np.arcsin(radius / distance) + 2 * np.pi / len(column_azimuth)
    offset = np.angle(np.exp(1j * (column_azimuth - np.arctan2(dy, dx))))
    return np.flatnonzero(np.abs(offset) <= half_width)


def _ray_boxes(origin, dirs, column_azimuth, boxes):
    """Nearest hit distance (inf for none) and box row of each ray of ``dirs`` (B, A, 3)."""
    t_best = np.full(dirs.shape[:2], np.inf)
    row_best = np.full(dirs.shape[:2], -1)
    for row, (cx, cy, yaw, length, width, z0, z1, _kind, _id) in enumerate(boxes):
        cols = _azimuth_columns(origin, (cx, cy), 0.5 * np.hypot(length, width), column_azimuth)
        if cols.size == 0:
            continue
        d = dirs[:, cols]
        c, s = np.cos(yaw), np.sin(yaw)
        ox, oy = origin[0] - cx, origin[1] - cy
        # Ray in the box frame (rotate by -yaw): slab test on each axis.
        local_origin = (c * ox + s * oy, -s * ox + c * oy, origin[2])
        local_dir = (c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2])
        bounds = ((-length / 2, length / 2), (-width / 2, width / 2), (z0, z1))
        t_near = np.full(d.shape[:2], -np.inf)
        t_far = np.full(d.shape[:2], np.inf)
        for o, dd, (lo, hi) in zip(local_origin, local_dir, bounds, strict=True):
            with np.errstate(divide="ignore", invalid="ignore"):
                t_a = (lo - o) / dd
                t_b = (hi - o) / dd
            parallel = dd == 0
            inside = (o >= lo) & (o <= hi)
            t_a = np.where(parallel, np.where(inside, -np.inf, np.inf), t_a)
            t_b = np.where(parallel, np.where(inside, np.inf, -np.inf), t_b)
            t_near = np.maximum(t_near, np.minimum(t_a, t_b))
            t_far = np.minimum(t_far, np.maximum(t_a, t_b))
        best = t_best[:, cols]
        hit = (t_near <= t_far) & (t_near > 0.0) & (t_near < best)
        t_best[:, cols] = np.where(hit, t_near, best)
        row_best[:, cols] = np.where(hit, row, row_best[:, cols])
    return t_best, row_best


def _ray_cylinders(origin, dirs, column_azimuth, cylinders):
    """Nearest hit distance and cylinder row of each ray against vertical cylinders (side, top)."""
    t_best = np.full(dirs.shape[:2], np.inf)
    row_best = np.full(dirs.shape[:2], -1)
    for row, (cx, cy, radius, z0, z1, _kind, _id) in enumerate(cylinders):
        cols = _azimuth_columns(origin, (cx, cy), radius, column_azimuth)
        if cols.size == 0:
            continue
        d = dirs[:, cols]
        ox, oy = origin[0] - cx, origin[1] - cy
        a = d[..., 0] ** 2 + d[..., 1] ** 2
        b = 2.0 * (ox * d[..., 0] + oy * d[..., 1])
        cc = ox * ox + oy * oy - radius * radius
        disc = b * b - 4 * a * cc
        with np.errstate(invalid="ignore", divide="ignore"):
            t_side = (-b - np.sqrt(disc)) / (2 * a)
            t_top = (z1 - origin[2]) / d[..., 2]
        z_side = origin[2] + t_side * d[..., 2]
        side_ok = (disc >= 0) & (t_side > 0) & (z_side >= z0) & (z_side <= z1)
        top_xy = (ox + t_top * d[..., 0]) ** 2 + (oy + t_top * d[..., 1]) ** 2
        top_ok = (t_top > 0) & (top_xy <= radius * radius)
        t = np.where(side_ok, t_side, np.inf)
        t = np.where(top_ok & (t_top < t), t_top, t)
        best = t_best[:, cols]
        hit = t < best
        t_best[:, cols] = np.where(hit, t, best)
        row_best[:, cols] = np.where(hit, row, row_best[:, cols])
    return t_best, row_best


def _ray_terrain(origin, dirs, terrain, t_max, step_m=0.3, bisections=18):
    """First crossing of each ray with the terrain before ``t_max`` (inf for none)."""
    n = len(dirs)
    t_hit = np.full(n, np.inf)
    active = np.arange(n)
    t_prev = np.full(n, 0.3)
    f_prev = (
        origin[2]
        + t_prev * dirs[:, 2]
        - terrain.height(origin[0] + t_prev * dirs[:, 0], origin[1] + t_prev * dirs[:, 1])
    )
    t_end = np.minimum(t_max, 200.0)
    while active.size:
        d = dirs[active]
        t_next = t_prev[active] + step_m * (1.0 + 0.02 * t_prev[active])
        f_next = (
            origin[2]
            + t_next * d[:, 2]
            - terrain.height(origin[0] + t_next * d[:, 0], origin[1] + t_next * d[:, 1])
        )
        crossed = f_next <= 0.0
        if crossed.any():
            rays = active[crossed]
            lo, hi = t_prev[rays].copy(), t_next[crossed].copy()
            dd = dirs[rays]
            for _ in range(bisections):
                mid = 0.5 * (lo + hi)
                f_mid = (
                    origin[2]
                    + mid * dd[:, 2]
                    - terrain.height(origin[0] + mid * dd[:, 0], origin[1] + mid * dd[:, 1])
                )
                below = f_mid <= 0.0
                hi = np.where(below, mid, hi)
                lo = np.where(below, lo, mid)
            t_hit[rays] = hi
        t_prev[active] = t_next
        f_prev[active] = f_next
        keep = ~crossed & (t_next < t_end[active])
        active = active[keep]
    return np.where(t_hit < t_max, t_hit, np.inf)


def cast_sweep(
    scene: Scene,
    rng: np.random.Generator,
    num_beams: int = 64,
    azimuth_steps: int = 1024,
    inclination_deg: tuple[float, float] = (-17.6, 2.4),
    max_range_m: float = 75.0,
    range_noise_m: float = 0.02,
    dropout: float = 0.03,
    sensor_xyz_m: tuple[float, float, float] = SENSOR_XYZ_M,
) -> Cloud:
    """Cast one sweep of ``num_beams x azimuth_steps`` rays into ``scene``; see the module doc."""
    origin = np.asarray(sensor_xyz_m, float)
    inclination = np.radians(np.linspace(inclination_deg[0], inclination_deg[1], num_beams))
    azimuth = -np.pi + 2 * np.pi * (np.arange(azimuth_steps) + rng.uniform(0, 1)) / azimuth_steps
    inc, az = np.meshgrid(inclination, azimuth, indexing="ij")
    dirs_image = np.stack(
        [np.cos(inc) * np.cos(az), np.cos(inc) * np.sin(az), np.sin(inc)], axis=-1
    )
    t_box, row_box = (a.reshape(-1) for a in _ray_boxes(origin, dirs_image, azimuth, scene.boxes))
    t_cyl, row_cyl = (
        a.reshape(-1) for a in _ray_cylinders(origin, dirs_image, azimuth, scene.cylinders)
    )
    dirs = dirs_image.reshape(-1, 3)
    t_obj = np.minimum(t_box, t_cyl)
    t_ter = _ray_terrain(origin, dirs, scene.terrain, np.minimum(t_obj, max_range_m))
    t = np.minimum(t_obj, t_ter)
    valid = (t < max_range_m) & (rng.random(len(t)) >= dropout)

    on_terrain = t_ter <= t_obj
    kind = np.full(len(t), KIND_GROUND, np.int8)
    object_id = np.full(len(t), -1, np.int64)
    box_hit = ~on_terrain & (t_box <= t_cyl)
    cyl_hit = ~on_terrain & ~box_hit
    kind[box_hit] = scene.boxes[row_box[box_hit], 7]
    object_id[box_hit] = scene.boxes[row_box[box_hit], 8]
    kind[cyl_hit] = scene.cylinders[row_cyl[cyl_hit], 5]
    object_id[cyl_hit] = scene.cylinders[row_cyl[cyl_hit], 6]

    t_noisy = t[valid] + rng.normal(0.0, range_noise_m, int(valid.sum()))
    points = origin + t_noisy[:, None] * dirs[valid]
    height = points[:, 2] - scene.terrain.height(points[:, 0], points[:, 1])
    return Cloud(
        points=points.astype(np.float32),
        is_ground=on_terrain[valid],
        kind=kind[valid],
        object_id=object_id[valid],
        height_above_ground_m=height.astype(np.float32),
    )


def street_sweep(
    seed: int = 0, azimuth_steps: int = 1024, terrain: Terrain | None = None, **scene_kwargs
) -> Cloud:
    """A street scene and one sweep of it, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    scene = make_scene(rng, terrain=terrain, **scene_kwargs)
    return cast_sweep(scene, rng, azimuth_steps=azimuth_steps)
