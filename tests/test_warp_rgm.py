"""Ego-motion compensation (SE(2) from poses, class and mass warps) and residual grid maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynocc.grids import Cell, GridSpec
from dynocc.grids.raytrace import ego_footprint_mask, sensor_grid_map
from dynocc.grids.rgm import residual_grid_map, residual_grid_maps
from dynocc.grids.warp import relative_se2, se2_matrix, warp_classes, warp_masses

SPEC = GridSpec()
SENSOR_XY = (1.2, 0.0)  # sensor origin in the vehicle frame, metres


def _pose(x, y, yaw, z=0.0, pitch=0.0, roll=0.0):
    """(4, 4) world_from_vehicle from position and Z-Y-X Euler angles (radians)."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    pose = np.eye(4)
    pose[:3, :3] = rz @ ry @ rx
    pose[:3, 3] = (x, y, z)
    return pose


def _world_to_vehicle(pose, points_xy):
    homogeneous = np.c_[points_xy, np.zeros(len(points_xy)), np.ones(len(points_xy))]
    return (np.linalg.inv(pose) @ homogeneous.T).T[:, :2]


def _cast_2d(pose, boxes, num_rays=7200, max_range=80.0):
    """A 2D LiDAR: returns (vehicle frame, metres) of rays from the sensor against
    axis-aligned world boxes ``(x_min, x_max, y_min, y_max)``; misses give no return."""
    origin = (pose @ np.array([*SENSOR_XY, 0.0, 1.0]))[:2]
    yaw = math.atan2(pose[1, 0], pose[0, 0])
    angles = yaw + np.linspace(-np.pi, np.pi, num_rays, endpoint=False) + 1e-4
    d = np.c_[np.cos(angles), np.sin(angles)]
    boxes = np.asarray(boxes, float)
    lo = np.stack([boxes[:, 0], boxes[:, 2]], axis=-1)[None]  # (1, B, 2)
    hi = np.stack([boxes[:, 1], boxes[:, 3]], axis=-1)[None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - origin) / d[:, None, :]
        t2 = (hi - origin) / d[:, None, :]
    t_near = np.minimum(t1, t2).max(axis=-1)
    t_far = np.maximum(t1, t2).min(axis=-1)
    t_near = np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)
    t = t_near.min(axis=1)
    hit = t < max_range
    world = origin + t[hit, None] * d[hit]
    return _world_to_vehicle(pose, world)


def _courtyard(extra=()):
    """Walls around a 50 m x 50 m courtyard (0.3 m thick), a few static blocks, ``extra``."""
    walls = [(-25, 25, 24.7, 25), (-25, 25, -25, -24.7), (24.7, 25, -25, 25), (-25, -24.7, -25, 25)]
    blocks = [(6, 8, 6, 9), (-12, -9, -5, -2), (3, 4, -10, -7), (-6, -5.5, 8, 14)]
    return walls + blocks + list(extra)


def _sgm(pose, boxes):
    points = _cast_2d(pose, boxes)
    return sensor_grid_map(points, SENSOR_XY, SPEC, ego_mask=ego_footprint_mask(SPEC))


# --------------------------------------------------------------------------- SE(2)


def test_relative_se2_maps_points_and_composes():
    rng = np.random.default_rng(0)
    poses = [
        _pose(*rng.uniform(-30, 30, 2), rng.uniform(-np.pi, np.pi), z=rng.uniform(-2, 2))
        for _ in range(3)
    ]
    a, b, c = poses
    ab, bc, ac = relative_se2(a, b), relative_se2(b, c), relative_se2(a, c)
    np.testing.assert_allclose(bc @ ab, ac, atol=1e-12)
    np.testing.assert_allclose(ab @ relative_se2(b, a), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(relative_se2(a, a), np.eye(3), atol=1e-12)
    # A world point seen from both frames.
    world = rng.uniform(-20, 20, (10, 2))
    in_a, in_b = _world_to_vehicle(a, world), _world_to_vehicle(b, world)
    mapped = (ab @ np.c_[in_a, np.ones(10)].T).T[:, :2]
    np.testing.assert_allclose(mapped, in_b, atol=1e-9)
    # By hand: the vehicle drove 2 m forward and turned 90 degrees left; a point 3 m ahead of
    # the old frame is now 1 m to its right: (0, -1).
    t = relative_se2(_pose(0, 0, 0), _pose(2, 0, np.pi / 2))
    np.testing.assert_allclose(t @ [3, 0, 1], [0, -1, 1], atol=1e-12)


def test_relative_se2_with_pitch_and_roll_keeps_the_yaw():
    a = _pose(1.0, 2.0, 0.3, pitch=0.02, roll=-0.01)
    b = _pose(3.0, 1.0, 0.5, pitch=-0.01, roll=0.02)
    t = relative_se2(a, b)
    assert math.atan2(t[1, 0], t[0, 0]) == pytest.approx(-0.2, abs=1e-3)  # 0.3 - 0.5
    np.testing.assert_allclose(t[:2, :2].T @ t[:2, :2], np.eye(2), atol=1e-12)  # a rotation
    ground = np.array([[5.0, 1.0], [-3.0, 4.0]])  # points on the vehicle's ground plane
    world = (a @ np.c_[ground, np.zeros(2), np.ones(2)].T).T
    in_b = (np.linalg.inv(b) @ world.T).T[:, :2]
    np.testing.assert_allclose((t @ np.c_[ground, np.ones(2)].T).T[:, :2], in_b, atol=0.05)


# --------------------------------------------------------------------------- warps


def _random_sgm(rng, spec=SPEC):
    return rng.integers(0, 4, spec.shape).astype(np.uint8)


def _rotation_about(x, y, angle):
    return se2_matrix(x, y, 0.0) @ se2_matrix(0, 0, angle) @ se2_matrix(-x, -y, 0.0)


def test_identity_warp_keeps_classes_and_drops_ego():
    rng = np.random.default_rng(1)
    grid = _random_sgm(rng)
    warped = warp_classes(grid, np.eye(3), SPEC)
    expected = np.where(grid == Cell.EGO, Cell.OCCLUDED, grid)
    np.testing.assert_array_equal(warped, expected)


@pytest.mark.parametrize("pivot_cell", [None, (40, 77)])
def test_rotation_by_90_degrees_maps_cells_exactly(pivot_cell):
    rng = np.random.default_rng(2)
    grid = rng.integers(0, 3, SPEC.shape).astype(np.uint8)  # no EGO: classes kept as they are
    masses = rng.dirichlet([1, 1, 1], SPEC.shape).transpose(2, 0, 1)[:2]
    if pivot_cell is None:  # about the vehicle origin, a cell corner
        transform = se2_matrix(0.0, 0.0, np.pi / 2)
        transform[np.abs(transform) < 1e-15] = 0.0
        ic = jc = SPEC.size / 2 - 0.5  # index of the (corner) pivot in centre units
    else:  # about a cell centre
        ic, jc = pivot_cell
        x, y = SPEC.cell_centers()
        transform = _rotation_about(x[ic, jc], y[ic, jc], np.pi / 2)
    # Rotating (x, y) by +90 degrees: target (di, dj) from the pivot takes source (dj, -di).
    i, j = np.indices(SPEC.shape)
    src_i = np.rint(ic + (j - jc)).astype(int)
    src_j = np.rint(jc - (i - ic)).astype(int)
    ok = (src_i >= 0) & (src_i < SPEC.size) & (src_j >= 0) & (src_j < SPEC.size)
    expected = np.full(SPEC.shape, Cell.OCCLUDED, np.uint8)
    expected[ok] = grid[src_i[ok], src_j[ok]]
    np.testing.assert_array_equal(warp_classes(grid, transform, SPEC), expected)
    expected_masses = np.zeros_like(masses)
    expected_masses[:, ok] = masses[:, src_i[ok], src_j[ok]]
    for method in ("bilinear", "nearest"):
        np.testing.assert_allclose(
            warp_masses(masses, transform, SPEC, method=method), expected_masses, atol=1e-12
        )
    # Four quarter turns are the identity.
    back = grid
    for _ in range(4):
        back = warp_classes(back, transform, SPEC)
    np.testing.assert_array_equal(
        back[ok & (back != Cell.OCCLUDED)], grid[ok & (back != Cell.OCCLUDED)]
    )


def test_whole_cell_translation_shifts_and_fills():
    rng = np.random.default_rng(3)
    grid = rng.integers(0, 3, SPEC.shape).astype(np.uint8)
    res = SPEC.resolution_m
    # The vehicle drove 3 cells forward: past points are 3 cells further back now.
    transform = se2_matrix(-3 * res, 0.0, 0.0)
    warped = warp_classes(grid, transform, SPEC, fill=Cell.FREE)
    np.testing.assert_array_equal(warped[3:], grid[:-3])
    assert (warped[:3] == Cell.FREE).all()


def test_mass_warp_stays_valid_and_vacuous_outside():
    rng = np.random.default_rng(4)
    masses = rng.dirichlet([0.5, 0.5, 0.5], SPEC.shape).transpose(2, 0, 1)[:2].astype(np.float32)
    for _ in range(5):
        transform = se2_matrix(*rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi))
        for method in ("bilinear", "nearest"):
            warped = warp_masses(masses, transform, SPEC, method=method)
            assert warped.dtype == np.float32 and warped.shape == masses.shape
            assert warped.min() >= 0 and warped.max() <= 1
            assert (warped[0].astype(np.float64) + warped[1] <= 1.0).all()
    far_away = warp_masses(masses, se2_matrix(100.0, 0.0, 0.0), SPEC)
    assert (far_away == 0).all()
    # A sub-cell shift conserves the total mass of the interior (smoothing only).
    interior = np.zeros_like(masses)
    interior[:, 20:100, 20:100] = masses[:, 20:100, 20:100]
    shifted = warp_masses(interior, se2_matrix(0.37 * SPEC.resolution_m, 0.0, 0.0), SPEC)
    np.testing.assert_allclose(shifted.sum(axis=(1, 2)), interior.sum(axis=(1, 2)), rtol=1e-5)


def test_border_fill_extends_the_last_rows_into_the_cells_the_grid_does_not_reach():
    """Driving 3 cells forward: the 3 front rows have no source. ``outside="vacuous"``
    leaves them empty; ``"border"`` repeats the old front row there; the rest is the same
    plain shift either way, for both methods."""
    rng = np.random.default_rng(5)
    masses = rng.dirichlet([0.5, 0.5, 0.5], SPEC.shape).transpose(2, 0, 1)[:2]
    forward = se2_matrix(-3 * SPEC.resolution_m, 0.0, 0.0)
    for method in ("bilinear", "nearest"):
        vacuous = warp_masses(masses, forward, SPEC, method=method)
        border = warp_masses(masses, forward, SPEC, method=method, outside="border")
        np.testing.assert_allclose(vacuous[:, 3:], masses[:, :-3], atol=1e-12)
        np.testing.assert_allclose(border[:, 3:], masses[:, :-3], atol=1e-12)
        assert (vacuous[:, :3] == 0).all()
        np.testing.assert_allclose(border[:, :3], np.repeat(masses[:, :1], 3, axis=1), atol=1e-12)
    # Backwards and sideways: the back rows, then the left and right columns, extend.
    for transform, expected_edge, region in (
        (se2_matrix(3 * SPEC.resolution_m, 0.0, 0.0), masses[:, -1:], np.s_[:, -3:]),
        (se2_matrix(0.0, -2 * SPEC.resolution_m, 0.0), masses[:, :, :1], np.s_[:, :, :2]),
        (se2_matrix(0.0, 2 * SPEC.resolution_m, 0.0), masses[:, :, -1:], np.s_[:, :, -2:]),
    ):
        for method in ("bilinear", "nearest"):
            border = warp_masses(masses, transform, SPEC, method=method, outside="border")
            target = np.broadcast_to(expected_edge, border[region].shape)
            np.testing.assert_allclose(border[region], target, atol=1e-12)
    # Far away every cell takes its nearest border cell: valid masses, nothing vacuous.
    far = warp_masses(masses, se2_matrix(100.0, 0.0, 0.3), SPEC, outside="border")
    assert (far.sum(axis=0) > 0).all() and (far.sum(axis=0) <= 1 + 1e-12).all()
    with pytest.raises(ValueError, match="outside fill"):
        warp_masses(masses, forward, SPEC, outside="mirror")


# --------------------------------------------------------------------------- RGM


def test_residual_grid_map_truth_table():
    classes = np.array([Cell.OCCLUDED, Cell.FREE, Cell.OCCUPIED, Cell.EGO], np.uint8)
    current, past = np.meshgrid(classes, classes, indexing="ij")
    rgm = residual_grid_map(current, past)
    expected = np.zeros((4, 4), np.uint8)
    expected[1, 2] = expected[2, 1] = 1  # free vs occupied, both ways
    np.testing.assert_array_equal(rgm, expected)


def _static_rgm_fraction(pose_past, pose_now, boxes):
    past, now = _sgm(pose_past, boxes), _sgm(pose_now, boxes)
    warped = warp_classes(past, relative_se2(pose_past, pose_now), SPEC)
    rgm = residual_grid_map(now, warped)
    known = np.isin(now, [Cell.FREE, Cell.OCCUPIED]) & np.isin(warped, [Cell.FREE, Cell.OCCUPIED])
    return rgm, known


def test_static_world_gives_almost_empty_rgm_after_compensation():
    boxes = _courtyard()
    pose_past = _pose(-1.0, 0.5, 0.1)
    pose_now = _pose(0.6, 1.2, 0.35)  # 1.7 m forward and 14 degrees of turn
    rgm, known = _static_rgm_fraction(pose_past, pose_now, boxes)
    assert known.sum() > 5000
    assert rgm.sum() / known.sum() < 0.015  # discretisation at the block edges only
    # Without compensation the same pair differs a lot: the test has teeth.
    past, now = _sgm(pose_past, boxes), _sgm(pose_now, boxes)
    naive = residual_grid_map(now, warp_classes(past, np.eye(3), SPEC))
    assert naive.sum() > 5 * rgm.sum()


def test_box_moved_by_one_metre_shows_at_old_and_new_edges():
    static = _courtyard()
    box_past = (10.0, 12.0, -1.0, 1.0)
    box_now = (10.0, 12.0, 0.0, 2.0)  # 1 m to the left in the world
    pose_past, pose_now = _pose(-0.5, 0.0, 0.0), _pose(0.5, 0.1, 0.05)
    past = _sgm(pose_past, static + [box_past])
    now = _sgm(pose_now, static + [box_now])
    rgm = residual_grid_map(now, warp_classes(past, relative_se2(pose_past, pose_now), SPEC))

    # Cell centres of the current grid in world coordinates.
    x, y = SPEC.cell_centers()
    centres = np.c_[x.ravel(), y.ravel(), np.zeros(x.size), np.ones(x.size)]
    world = (pose_now @ centres.T).T[:, :2].reshape(*SPEC.shape, 2)

    def near_face(y_lo, y_hi, x_face=10.0, tol=0.45):
        return (
            (np.abs(world[..., 0] - x_face) < tol)
            & (world[..., 1] > y_lo - 0.2)
            & (world[..., 1] < y_hi + 0.2)
        )

    old_edge = near_face(-1.0, 0.0)  # the part of the old front face the box left
    new_edge = near_face(1.0, 2.0)  # the part of the new front face it moved into
    assert rgm[old_edge].sum() >= 2
    assert rgm[new_edge].sum() >= 2

    # Little residual elsewhere (more than 1 m from both box positions).
    def dist_to_box(box):
        dx = np.maximum(np.maximum(box[0] - world[..., 0], world[..., 0] - box[1]), 0)
        dy = np.maximum(np.maximum(box[2] - world[..., 1], world[..., 1] - box[3]), 0)
        return np.hypot(dx, dy)

    elsewhere = (dist_to_box(box_past) > 1.0) & (dist_to_box(box_now) > 1.0)
    known = np.isin(now, [Cell.FREE, Cell.OCCUPIED])
    assert rgm[elsewhere].sum() < 0.015 * known.sum()
    assert rgm[~elsewhere].sum() >= 4


def test_residual_grid_maps_offsets_and_validity():
    boxes = _courtyard()
    poses = np.stack([_pose(0.8 * t, 0.05 * t, 0.02 * t) for t in range(6)])
    sgms = np.stack([_sgm(p, boxes) for p in poses])
    offsets = [1, 3]
    rgms, valid = residual_grid_maps(sgms, poses, offsets, SPEC)
    assert rgms.shape == (6, 2, *SPEC.shape) and rgms.dtype == np.uint8
    expected_valid = np.array([[t >= k for k in offsets] for t in range(6)])
    np.testing.assert_array_equal(valid, expected_valid)
    assert not rgms[~valid].any()  # flagged, all zero
    # Each valid map is the pairwise RGM, and small for this static world.
    for t in range(6):
        for n, k in enumerate(offsets):
            if not valid[t, n]:
                continue
            past = warp_classes(sgms[t - k], relative_se2(poses[t - k], poses[t]), SPEC)
            np.testing.assert_array_equal(rgms[t, n], residual_grid_map(sgms[t], past))
            assert rgms[t, n].sum() < 0.02 * (sgms[t] != Cell.OCCLUDED).sum()
    with pytest.raises(ValueError):
        residual_grid_maps(sgms, poses, [0], SPEC)


def test_rgm_tolerance_ignores_one_cell_jitter_but_not_motion():
    """A wall shifted by one cell (warp aliasing) is a change at r = 0, none at r = 1; a car
    moved by three cells is still a change at r = 1 (on its leading and trailing cells)."""
    from dynocc.grids.rgm import residual_grid_map

    past = np.full((16, 16), Cell.FREE, np.uint8)
    current = past.copy()
    past[2:14, 3] = Cell.OCCUPIED
    current[2:14, 4] = Cell.OCCUPIED  # the wall, one cell over
    past[10:12, 8:10] = Cell.OCCUPIED
    current[10:12, 11:13] = Cell.OCCUPIED  # the car, three cells over
    strict = residual_grid_map(current, past, 0)
    tolerant = residual_grid_map(current, past, 1)
    assert strict[2:14, 3:5].all()
    assert not tolerant[:, :6].any()
    assert tolerant[10:12, 11:13].all() and tolerant[10:12, 8:10].all()
    assert (tolerant <= strict).all()
    # occluded cells never count, with or without tolerance
    current[0, :] = Cell.OCCLUDED
    assert not residual_grid_map(current, past, 1)[0].any()
