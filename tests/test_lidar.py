"""Properties of the ray-casting LiDAR: analytic ranges, occlusion, terrain, frames, noise."""

from __future__ import annotations

import re

import numpy as np
import pytest

from dynocc.data.sim.lidar import LidarConfig, Sweep, cast_sweep
from dynocc.data.sim.scene import NO_HIT, TERRAIN_HIT, Heightfield, Primitives, Scene

MOUNT = np.array([1.43, 0.0, 2.18])


def small_config(**overrides) -> LidarConfig:
    """21 uniform beams over [-10, 10] deg (beam 10 is horizontal), 361 columns (column 180
    looks straight ahead), no noise, no dropout."""
    values = dict(
        num_beams=21,
        inclination_min_deg=-10.0,
        inclination_max_deg=10.0,
        beam_spacing="uniform",
        azimuth_steps=361,
        range_noise_std_m=0.0,
        dropout_prob=0.0,
    )
    values.update(overrides)
    return LidarConfig(**values)


AHEAD = 180  # column with azimuth 0 in small_config
HORIZONTAL = 10  # beam with inclination 0 in small_config


def flat_terrain(height: float = 0.0, half_extent: float = 100.0, resolution: float = 0.5):
    n = int(round(2 * half_extent / resolution)) + 1
    return Heightfield(
        origin_xy=np.array([-half_extent, -half_extent]),
        resolution_m=resolution,
        heights=np.full((n, n), height, np.float32),
    )


def primitives(boxes=(), cylinders=(), spheres=()) -> Primitives:
    """Boxes ``(center, size, yaw)``, cylinders ``(center_xy, radius, (bottom, top))``,
    spheres ``(center, radius)``; object indices are boxes, then cylinders, then spheres."""
    p = Primitives.empty()
    nb, nc = len(boxes), len(cylinders)
    if boxes:
        p.box_center = np.array([b[0] for b in boxes], float)
        p.box_size = np.array([b[1] for b in boxes], float)
        p.box_yaw = np.array([b[2] for b in boxes], float)
        p.box_object = np.arange(nb, dtype=np.int32)
    if cylinders:
        p.cyl_center_xy = np.array([c[0] for c in cylinders], float)
        p.cyl_radius = np.array([c[1] for c in cylinders], float)
        p.cyl_z = np.array([c[2] for c in cylinders], float)
        p.cyl_object = np.arange(nb, nb + nc, dtype=np.int32)
    if spheres:
        p.sph_center = np.array([s[0] for s in spheres], float)
        p.sph_radius = np.array([s[1] for s in spheres], float)
        p.sph_object = np.arange(nb + nc, nb + nc + len(spheres), dtype=np.int32)
    return p


def pose_from(yaw=0.0, pitch=0.0, roll=0.0, xyz=(0.0, 0.0, 0.0)) -> np.ndarray:
    """World-from-vehicle pose, rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    cy, sy, cp, sp, cr, sr = (f(a) for a in (yaw, pitch, roll) for f in (np.cos, np.sin))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    pose = np.eye(4)
    pose[:3, :3] = rz @ ry @ rx
    pose[:3, 3] = xyz
    return pose


def sweep_of(scene, config, pose=None, seed=0) -> Sweep:
    return cast_sweep(
        scene, np.eye(4) if pose is None else pose, config, np.random.default_rng(seed)
    )


def to_world(sweep: Sweep, pose: np.ndarray) -> np.ndarray:
    return sweep.points_vehicle.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]


def box_distance(points, center, size, yaw):
    """Signed distance of world points to an oriented box, metres."""
    c, s = np.cos(yaw), np.sin(yaw)
    d = points - center
    local = np.stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]), axis=1)
    q = np.abs(local) - np.asarray(size) / 2
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def cylinder_distance(points, center_xy, radius, z_range):
    """Signed distance of world points to a vertical finite cylinder, metres."""
    radial = np.hypot(points[:, 0] - center_xy[0], points[:, 1] - center_xy[1]) - radius
    axial = np.abs(points[:, 2] - 0.5 * (z_range[0] + z_range[1])) - 0.5 * (z_range[1] - z_range[0])
    q = np.stack((radial, axial), axis=1)
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def range_at(sweep: Sweep, beam: int, column: int) -> float:
    assert sweep.hit[beam, column] != NO_HIT, "expected a return on this ray"
    return float(sweep.ranges[beam, column])


# ------------------------------------------------------------------------------------
# Analytic ranges.


def test_box_ahead_returns_analytic_range_and_consistent_outputs():
    scene = Scene(flat_terrain(), primitives(boxes=[((20.0, 0.0, 1.5), (4.0, 3.0, 3.0), 0.0)]), [])
    config = small_config()
    sweep = sweep_of(scene, config)
    inclinations = config.beam_inclinations_rad()
    face_distance = 18.0 - MOUNT[0]
    checked = 0
    for beam in range(config.num_beams):
        expected = face_distance / np.cos(inclinations[beam])
        z_at_face = MOUNT[2] + face_distance * np.tan(inclinations[beam])
        if 0.05 < z_at_face < 2.95:
            assert sweep.hit[beam, AHEAD] == 0
            assert range_at(sweep, beam, AHEAD) == pytest.approx(expected, abs=1e-4)
            checked += 1
    assert checked >= 5

    # The sparse outputs agree with the range image.
    assert sweep.points_vehicle.dtype == np.float32 and sweep.points_vehicle.shape[1] == 3
    assert sweep.ranges.shape == sweep.hit.shape == (config.num_beams, config.azimuth_steps)
    np.testing.assert_array_equal(sweep.hit[sweep.beam, sweep.column], sweep.object_index)
    np.testing.assert_allclose(
        np.linalg.norm(sweep.points_vehicle - MOUNT, axis=1),
        sweep.ranges[sweep.beam, sweep.column],
        atol=1e-4,
    )
    assert np.all(sweep.ranges[sweep.hit == NO_HIT] == 0)
    assert np.count_nonzero(sweep.hit != NO_HIT) == sweep.num_points


def test_yawed_box_edge_range_and_noise_within_four_sigma():
    # A 2 m cube yawed by 45 deg presents its vertical edge at x = 20 - sqrt(2).
    scene = Scene(
        flat_terrain(), primitives(boxes=[((20.0, 0.0, 1.0), (2.0, 2.0, 2.0), np.pi / 4)]), []
    )
    config = small_config()
    inclinations = config.beam_inclinations_rad()
    edge_distance = 20.0 - np.sqrt(2.0) - MOUNT[0]
    beams = [
        b
        for b in range(config.num_beams)
        if 0.05 < MOUNT[2] + edge_distance * np.tan(inclinations[b]) < 1.95
    ]
    assert len(beams) >= 3
    expected = edge_distance / np.cos(inclinations[beams])

    exact = sweep_of(scene, config)
    np.testing.assert_allclose(exact.ranges[beams, AHEAD], expected, atol=1e-4)

    noisy_config = small_config(range_noise_std_m=0.02)
    for seed in range(5):
        noisy = sweep_of(scene, noisy_config, seed=seed)
        assert np.all(noisy.hit[beams, AHEAD] == 0)
        assert np.all(np.abs(noisy.ranges[beams, AHEAD] - expected) < 4 * 0.02)


def test_cylinder_side_and_cap_ranges():
    tall = ((12.0, 0.0), 0.5, (0.0, 5.0))
    stump = ((-3.5, 0.0), 1.5, (0.0, 1.0))  # behind the sensor, seen from above
    scene = Scene(flat_terrain(), primitives(cylinders=[tall, stump]), [])
    config = small_config(num_beams=32, inclination_min_deg=-30.0, inclination_max_deg=10.0)
    sweep = sweep_of(scene, config)
    inclinations = config.beam_inclinations_rad()

    side_distance = 12.0 - 0.5 - MOUNT[0]
    side_beams = [
        b
        for b in range(config.num_beams)
        if 0.05 < MOUNT[2] + side_distance * np.tan(inclinations[b]) < 4.95
    ]
    assert len(side_beams) >= 5
    np.testing.assert_allclose(
        sweep.ranges[side_beams, AHEAD], side_distance / np.cos(inclinations[side_beams]), atol=1e-4
    )

    # Rays straight backwards (column 0 and W-1 straddle azimuth pi) that meet the top cap.
    behind = 0
    azimuth = config.column_azimuths_rad()[behind]
    cap_hits = 0
    for beam in range(config.num_beams):
        if inclinations[beam] >= 0:
            continue
        cap_range = (MOUNT[2] - 1.0) / np.sin(-inclinations[beam])
        horizontal = cap_range * np.cos(inclinations[beam])
        hit_xy = MOUNT[:2] + horizontal * np.array([np.cos(azimuth), np.sin(azimuth)])
        if np.hypot(*(hit_xy - stump[0])) < 1.45:
            assert sweep.hit[beam, behind] == 1
            assert range_at(sweep, beam, behind) == pytest.approx(cap_range, abs=1e-4)
            cap_hits += 1
    assert cap_hits >= 3

    # Every cylinder return lies on its cylinder's surface.
    world = to_world(sweep, np.eye(4))
    for index, (center_xy, radius, z_range) in enumerate([tall, stump]):
        on = sweep.object_index == index
        assert on.any()
        assert np.all(np.abs(cylinder_distance(world[on], center_xy, radius, z_range)) < 1e-4)


def test_sphere_range_and_surface():
    scene = Scene(flat_terrain(), primitives(spheres=[((15.0, 0.0, MOUNT[2]), 2.0)]), [])
    config = small_config()
    sweep = sweep_of(scene, config)
    assert range_at(sweep, HORIZONTAL, AHEAD) == pytest.approx(15.0 - MOUNT[0] - 2.0, abs=1e-5)
    on = sweep.object_index == 0
    assert on.sum() > 20
    world = to_world(sweep, np.eye(4))
    distance = np.linalg.norm(world[on] - (15.0, 0.0, MOUNT[2]), axis=1)
    np.testing.assert_allclose(distance, 2.0, atol=1e-4)


# ------------------------------------------------------------------------------------
# Occlusion, terrain.


def test_box_behind_box_is_occluded():
    front = ((15.0, 0.0, 1.25), (2.0, 4.0, 2.5), 0.0)
    hidden = ((25.0, 0.0, 0.5), (1.0, 1.0, 1.0), 0.3)
    config = small_config(num_beams=32, azimuth_steps=720)
    alone = sweep_of(Scene(flat_terrain(), primitives(boxes=[hidden]), []), config)
    assert np.count_nonzero(alone.object_index == 0) > 5  # visible without the occluder

    sweep = sweep_of(Scene(flat_terrain(), primitives(boxes=[front, hidden]), []), config)
    assert np.count_nonzero(sweep.object_index == 0) > 50
    assert not np.any(sweep.object_index == 1)

    # A box right behind a wide wall: its bounding sphere starts before the wall's surface,
    # so it is tested after the wall's hit and must still lose.
    wall = ((10.0, 0.0, 2.5), (0.2, 20.0, 5.0), 0.0)
    tucked = ((11.2, 0.0, 1.0), (2.0, 2.0, 2.0), 0.0)
    sweep = sweep_of(Scene(flat_terrain(), primitives(boxes=[wall, tucked]), []), config)
    assert np.count_nonzero(sweep.object_index == 0) > 50
    assert not np.any(sweep.object_index == 1)


def test_ground_ranges_on_flat_terrain():
    config = small_config(num_beams=16, inclination_min_deg=-25.0, inclination_max_deg=-1.0)
    sweep = sweep_of(Scene(flat_terrain(0.0), Primitives.empty(), []), config)
    inclinations = config.beam_inclinations_rad()
    expected = MOUNT[2] / np.sin(-inclinations)
    for beam in range(config.num_beams):
        if expected[beam] < config.max_range_m:
            assert np.all(sweep.hit[beam] == TERRAIN_HIT)
            np.testing.assert_allclose(sweep.ranges[beam], expected[beam], rtol=1e-5)
        else:
            assert np.all(sweep.hit[beam] == NO_HIT)


def bumpy_terrain(curb_y: float = 4.0, resolution: float = 0.1, half_extent: float = 40.0):
    """Sloped, bumpy terrain with a 0.15 m curb between the samples either side of y = curb_y.

    Smaller than the sensor's reach, so rays also meet the clamped extension beyond it.
    Returns the heightfield and the height function without the curb.
    """
    n = int(round(2 * half_extent / resolution)) + 1
    axis = -half_extent + resolution * np.arange(n)
    x, y = np.meshgrid(axis, axis, indexing="ij")

    def base(px, py):
        return 0.04 * px + 0.02 * py + 0.15 * np.sin(px / 3.0) * np.cos(py / 4.0)

    heights = base(x, y) + np.where(y > curb_y + 1e-9, 0.15, 0.0)
    terrain = Heightfield(
        np.array([-half_extent, -half_extent]), resolution, heights.astype(np.float32)
    )
    return terrain, base


def test_terrain_returns_lie_on_sloped_bumpy_heightfield_with_visible_curb():
    terrain, base = bumpy_terrain()
    scene = Scene(terrain, Primitives.empty(), [])
    config = LidarConfig(num_beams=16, azimuth_steps=360, range_noise_std_m=0.0, dropout_prob=0.0)
    pose = pose_from(yaw=0.3, xyz=(0.0, 0.0, float(terrain.height_at(0.0, 0.0))))
    sweep = sweep_of(scene, config, pose)
    world = to_world(sweep, pose)
    assert np.all(sweep.object_index == TERRAIN_HIT)
    assert sweep.num_points > 0.5 * 16 * 360  # every downward ray meets the uphill terrain
    error = world[:, 2] - terrain.height_at(world[:, 0], world[:, 1])
    assert np.max(np.abs(error)) < 0.02
    assert np.any(np.abs(world[:, 0]) > 40.0) or np.any(np.abs(world[:, 1]) > 40.0)

    # Both sides of the curb are seen, at levels 0.15 m apart.
    near_curb = np.abs(world[:, 0]) < 15.0
    above = world[:, 2] - base(world[:, 0], world[:, 1])
    sidewalk = near_curb & (world[:, 1] > 4.2) & (world[:, 1] < 8.0)
    road = near_curb & (world[:, 1] < 3.9) & (world[:, 1] > -4.0)
    assert sidewalk.sum() > 20 and road.sum() > 20
    np.testing.assert_allclose(above[sidewalk], 0.15, atol=0.02)
    np.testing.assert_allclose(above[road], 0.0, atol=0.02)
    assert_rays_stay_above_terrain_before_their_hit(sweep, pose, terrain)


def assert_rays_stay_above_terrain_before_their_hit(sweep, pose, terrain, step=0.05):
    """The return is the first crossing: samples along each ray before it are above ground."""
    origin = pose[:3, :3] @ sweep.sensor_origin_vehicle + pose[:3, 3]
    directions = to_world(sweep, pose) - origin
    ranges = np.linalg.norm(directions, axis=1)
    directions /= ranges[:, None]
    fractions = np.arange(step, 1.0, step / ranges.max())
    for chunk in np.array_split(np.arange(len(ranges)), max(1, len(ranges) // 500)):
        t = np.minimum(fractions[None, :] * ranges.max(), ranges[chunk, None] - 0.02)
        samples = origin + t[..., None] * directions[chunk, None, :]
        clearance = samples[..., 2] - terrain.height_at(samples[..., 0], samples[..., 1])
        assert clearance.min() > -0.01


def test_rough_twisted_terrain_first_crossing_on_the_surface():
    # Coarse random heights make strongly twisted bilinear cells and many grazing rays.
    rng = np.random.default_rng(5)
    terrain = Heightfield(
        np.array([-40.0, -40.0]), 0.5, rng.uniform(-0.4, 0.4, (161, 161)).astype(np.float32)
    )
    terrain.heights[78:83, 78:83] = -0.5  # keep the sensor clear of the ground
    scene = Scene(terrain, Primitives.empty(), [])
    config = LidarConfig(
        num_beams=24,
        azimuth_steps=240,
        range_noise_std_m=0.0,
        dropout_prob=0.0,
        mount_xyz_m=(0.0, 0.0, 1.0),
    )
    pose = pose_from(pitch=0.05)
    sweep = sweep_of(scene, config, pose)
    assert sweep.num_points > 0.6 * 24 * 240
    world = to_world(sweep, pose)
    error = world[:, 2] - terrain.height_at(world[:, 0], world[:, 1])
    assert np.max(np.abs(error)) < 0.005
    assert_rays_stay_above_terrain_before_their_hit(sweep, pose, terrain)


def test_curb_face_hit_by_grazing_rays():
    # A sensor just above the road looking at a curb 0.15 m high: low rays stop at the
    # curb step instead of reaching the sidewalk behind it.
    terrain = flat_terrain(resolution=0.1, half_extent=30.0)
    axis = terrain.origin_xy[0] + terrain.resolution_m * np.arange(terrain.heights.shape[0])
    terrain.heights[axis > 5.0 + 1e-9, :] = 0.15
    scene = Scene(terrain, Primitives.empty(), [])
    config = small_config(
        num_beams=40,
        inclination_min_deg=-20.0,
        inclination_max_deg=-0.5,
        mount_xyz_m=(0.0, 0.0, 0.3),
    )
    sweep = sweep_of(scene, config)
    world = to_world(sweep, np.eye(4))
    error = world[:, 2] - terrain.height_at(world[:, 0], world[:, 1])
    assert np.max(np.abs(error)) < 0.01
    ahead = sweep.column == AHEAD
    in_step = ahead & (world[:, 0] > 5.0) & (world[:, 0] < 5.1)
    assert np.any(in_step)
    np.testing.assert_allclose(world[ahead & (world[:, 0] > 5.1), 2], 0.15, atol=1e-6)


# ------------------------------------------------------------------------------------
# Frames: yaw, pitch and roll.


def mixed_scene(terrain=None) -> tuple[Scene, list]:
    boxes = [
        ((12.3, 3.1, 0.8), (4.5, 1.9, 1.6), 0.37),
        ((-9.1, -6.7, 1.0), (4.0, 2.0, 2.0), 1.2),
        ((3.3, -15.2, 4.0), (12.0, 6.0, 8.0), -0.2),
    ]
    cylinders = [((6.7, -4.1), 0.25, (0.0, 6.0)), ((-5.2, 8.9), 0.4, (0.0, 3.0))]
    spheres = [((-14.2, 2.7, 4.0), 2.1), ((2.1, 11.6, 2.5), 1.3)]
    shapes = (
        [("box", b) for b in boxes]
        + [("cylinder", c) for c in cylinders]
        + [("sphere", s) for s in spheres]
    )
    scene = Scene(terrain or flat_terrain(), primitives(boxes, cylinders, spheres), [])
    return scene, shapes


def surface_distance(kind, shape, points):
    if kind == "box":
        return box_distance(points, np.array(shape[0]), shape[1], shape[2])
    if kind == "cylinder":
        return cylinder_distance(points, shape[0], shape[1], shape[2])
    return np.linalg.norm(points - np.array(shape[0]), axis=1) - shape[1]


def test_yawing_the_vehicle_rotates_the_vehicle_frame_points():
    scene, _ = mixed_scene()
    config = LidarConfig(
        num_beams=16,
        azimuth_steps=360,
        range_noise_std_m=0.0,
        dropout_prob=0.0,
        mount_xyz_m=(0.0, 0.0, 2.18),
    )  # on the yaw axis: same world rays
    position = (0.4, -0.3, 0.0)
    straight = sweep_of(scene, config, pose_from(xyz=position))
    turned = sweep_of(scene, config, pose_from(yaw=np.pi / 2, xyz=position))
    quarter = config.azimuth_steps // 4
    # Column c of the turned sweep looks where column c + W/4 of the straight one looks.
    np.testing.assert_array_equal(turned.hit, np.roll(straight.hit, -quarter, axis=1))
    np.testing.assert_allclose(turned.ranges, np.roll(straight.ranges, -quarter, axis=1), atol=1e-4)
    assert len(set(straight.object_index.tolist())) >= 6

    image = np.zeros((config.num_beams, config.azimuth_steps, 3), np.float32)
    image[straight.beam, straight.column] = straight.points_vehicle
    expected = np.roll(image, -quarter, axis=1)[turned.beam, turned.column]
    rotate_minus_90 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(turned.points_vehicle, expected @ rotate_minus_90.T, atol=1e-3)


def test_rotating_world_and_pose_together_leaves_the_sweep_unchanged():
    scene, _ = mixed_scene()
    angle = np.pi / 2
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p = scene.primitives
    rotated = Primitives(
        box_center=p.box_center @ rot.T,
        box_size=p.box_size,
        box_yaw=p.box_yaw + angle,
        box_object=p.box_object,
        cyl_center_xy=p.cyl_center_xy @ rot[:2, :2].T,
        cyl_radius=p.cyl_radius,
        cyl_z=p.cyl_z,
        cyl_object=p.cyl_object,
        sph_center=p.sph_center @ rot.T,
        sph_radius=p.sph_radius,
        sph_object=p.sph_object,
    )
    config = LidarConfig(num_beams=16, azimuth_steps=360, range_noise_std_m=0.0, dropout_prob=0.0)
    pose = pose_from(yaw=0.2, xyz=(1.0, 2.0, 0.0))
    turned_pose = np.eye(4)
    turned_pose[:3, :3] = rot
    a = sweep_of(scene, config, pose)
    b = sweep_of(Scene(scene.terrain, rotated, []), config, turned_pose @ pose)
    np.testing.assert_array_equal(a.hit, b.hit)
    np.testing.assert_allclose(a.points_vehicle, b.points_vehicle, atol=1e-3)


def test_pitched_and_rolled_pose_points_lie_on_primitive_surfaces():
    terrain, _ = bumpy_terrain()
    scene, shapes = mixed_scene(terrain)
    config = LidarConfig(num_beams=32, azimuth_steps=720, range_noise_std_m=0.0, dropout_prob=0.0)
    pose = pose_from(
        yaw=0.7, pitch=0.09, roll=-0.05, xyz=(0.5, -0.5, float(terrain.height_at(0.5, -0.5)))
    )
    sweep = sweep_of(scene, config, pose)
    world = to_world(sweep, pose)
    for index, (kind, shape) in enumerate(shapes):
        on = sweep.object_index == index
        assert on.sum() > 5, f"{kind} {index} not seen"
        assert np.max(np.abs(surface_distance(kind, shape, world[on]))) < 1e-3
    ground = sweep.object_index == TERRAIN_HIT
    error = world[ground, 2] - terrain.height_at(world[ground, 0], world[ground, 1])
    assert np.max(np.abs(error)) < 0.02

    # The tilt is really applied: the level pose sees different ranges.
    level = sweep_of(scene, config, pose_from(yaw=0.7, xyz=pose[:3, 3]))
    assert np.mean(np.abs(level.ranges - sweep.ranges)) > 0.1


def test_sensor_inside_a_solid_does_not_see_it_and_excluded_objects_are_invisible():
    ego = ((1.4, 0.0, 1.2), (5.0, 2.0, 2.4), 0.0)  # contains the sensor at z = 2.18
    other = ((12.0, 0.0, 1.0), (2.0, 2.0, 2.0), 0.0)
    scene = Scene(flat_terrain(), primitives(boxes=[ego, other]), [])
    config = small_config()
    sweep = sweep_of(scene, config)
    assert not np.any(sweep.object_index == 0)
    assert np.any(sweep.object_index == 1)
    assert np.any(sweep.object_index == TERRAIN_HIT)
    hidden = cast_sweep(scene, np.eye(4), config, np.random.default_rng(0), exclude_objects=[1])
    assert not np.any(hidden.object_index == 1)
    assert np.any(hidden.object_index == TERRAIN_HIT)


# ------------------------------------------------------------------------------------
# Randomness and range limits.


def test_same_seed_same_sweep_different_seed_different_noise():
    scene, _ = mixed_scene()
    config = LidarConfig(num_beams=16, azimuth_steps=360)
    a = sweep_of(scene, config, seed=7)
    b = sweep_of(scene, config, seed=7)
    for name in ("points_vehicle", "object_index", "ranges", "hit", "beam", "column"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    c = sweep_of(scene, config, seed=8)
    both = (a.hit != NO_HIT) & (c.hit != NO_HIT)
    assert both.sum() > 1000
    difference = a.ranges[both] - c.ranges[both]
    assert np.count_nonzero(difference) > 0.99 * both.sum()
    # Two independent N(0, s^2) draws differ with standard deviation sqrt(2) s.
    assert np.std(difference) == pytest.approx(np.sqrt(2) * config.range_noise_std_m, rel=0.1)


@pytest.mark.parametrize("dropout_prob", [0.03, 0.25])
def test_dropout_fraction_matches_probability(dropout_prob):
    scene, _ = mixed_scene()
    kept = sweep_of(scene, LidarConfig(num_beams=32, azimuth_steps=720, dropout_prob=0.0), seed=3)
    thinned = sweep_of(
        scene, LidarConfig(num_beams=32, azimuth_steps=720, dropout_prob=dropout_prob), seed=3
    )
    had_return = kept.hit != NO_HIT
    assert not np.any(thinned.hit[~had_return] != NO_HIT)
    lost = had_return & (thinned.hit == NO_HIT)
    n = had_return.sum()
    fraction = lost.sum() / n
    sigma = np.sqrt(dropout_prob * (1 - dropout_prob) / n)
    assert abs(fraction - dropout_prob) < 4 * sigma


def test_no_returns_beyond_max_range_or_inside_min_range():
    near_box = ((2.4, 0.0, 2.0), (0.2, 0.4, 0.4), 0.0)  # 0.87 m ahead of the sensor
    far_box = ((30.0, 0.0, 2.0), (2.0, 30.0, 4.0), 0.0)
    scene = Scene(flat_terrain(), primitives(boxes=[near_box, far_box]), [])
    config = small_config(max_range_m=20.0, min_range_m=1.0, range_noise_std_m=0.05)
    sweep = sweep_of(scene, config)
    assert sweep.num_points > 1000
    distance = np.linalg.norm(sweep.points_vehicle - MOUNT, axis=1)
    assert distance.max() <= 20.0 + 1e-4 and sweep.ranges.max() <= 20.0
    assert distance.min() >= 1.0 - 1e-4
    assert not np.any(sweep.object_index == 1)  # the far wall is beyond range
    assert not np.any(sweep.object_index == 0)  # the near box is inside the minimum range
    assert sweep.hit[HORIZONTAL, AHEAD] == NO_HIT  # blocked by the near box: no return
    longer = sweep_of(scene, small_config(max_range_m=75.0, min_range_m=0.5))
    assert np.any(longer.object_index == 0) and np.any(longer.object_index == 1)


# ------------------------------------------------------------------------------------
# Configuration.


def test_default_config_is_valid_and_beams_are_denser_near_the_horizon():
    config = LidarConfig()
    config.validate()
    inclinations = np.degrees(config.beam_inclinations_rad())
    assert inclinations.shape == (64,) and inclinations.dtype == np.float64
    assert np.all(np.diff(inclinations) > 0)
    assert inclinations[0] == pytest.approx(-17.6) and inclinations[-1] == pytest.approx(2.4)
    spacing = np.diff(inclinations)
    at_horizon = spacing[np.argmin(np.abs(inclinations[:-1]))]
    assert at_horizon < 0.5 * spacing[0]
    uniform = np.degrees(LidarConfig(beam_spacing="uniform").beam_inclinations_rad())
    np.testing.assert_allclose(np.diff(uniform), 20.0 / 63)
    azimuths = config.column_azimuths_rad()
    assert azimuths.shape == (2650,) and azimuths[0] > -np.pi and azimuths[-1] < np.pi


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("num_beams", -3, "num_beams must be > 0, got -3"),
        ("num_beams", 2.5, "num_beams"),
        ("azimuth_steps", 0, "azimuth_steps"),
        ("inclination_min_deg", 5.0, "inclination_min_deg must be < inclination_max_deg"),
        ("inclination_max_deg", 95.0, "inclination_max_deg"),
        ("beam_spacing", "random", "beam_spacing"),
        ("max_range_m", -1.0, "max_range_m"),
        ("min_range_m", 80.0, "min_range_m"),
        ("range_noise_std_m", -0.1, "range_noise_std_m"),
        ("dropout_prob", 1.0, "dropout_prob must be in [0, 1), got 1.0"),
        ("dropout_prob", float("nan"), "dropout_prob"),
        ("mount_xyz_m", (1.0, 2.0), "mount_xyz_m"),
        ("rate_hz", 0.0, "rate_hz"),
    ],
)
def test_validate_names_the_bad_field(field, value, message):
    config = LidarConfig(**{field: value})
    with pytest.raises(ValueError, match=re.escape(message)):
        config.validate()
    with pytest.raises(ValueError, match=field):
        cast_sweep(
            Scene(flat_terrain(), Primitives.empty(), []),
            np.eye(4),
            config,
            np.random.default_rng(0),
        )


def test_rejects_a_non_rigid_pose():
    pose = np.eye(4)
    pose[0, 0] = 2.0
    with pytest.raises(ValueError, match="vehicle_pose"):
        sweep_of(Scene(flat_terrain(), Primitives.empty(), []), small_config(), pose)
