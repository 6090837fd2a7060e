"""Sensor grid map by ray tracing: geometric properties against brute-force checks."""

from __future__ import annotations

import numpy as np
import pytest

from dynocc.grids import Cell, GridSpec
from dynocc.grids.raytrace import (
    border_ray_grid_map,
    ego_footprint_mask,
    sensor_grid_map,
    sensor_grid_map_from_returns,
)

METHODS = ("wedges", "traversal")
DEFAULT = GridSpec()  # 128 cells of 1/3 m
EXACT = GridSpec(size=16, resolution_m=1.0)  # cell boundaries exactly representable


def _to_uv(spec: GridSpec, xy: np.ndarray) -> np.ndarray:
    """Continuous grid coordinates (u, v), same arithmetic as GridSpec.cell_of."""
    xy = np.asarray(xy, dtype=np.float64)
    half, res = spec.half_extent_m, spec.resolution_m
    return np.stack([(half - xy[..., 0]) / res, (half - xy[..., 1]) / res], axis=-1)


def _segments_touch_cells(start_uv, ends_uv, cells, eps=1e-7):
    """(num_cells,) bool: the closed cell square, grown by ``eps`` cells, meets at least one
    of the segments from ``start_uv`` to each of ``ends_uv`` (Liang-Barsky clipping)."""
    start = np.asarray(start_uv, float)
    d = np.asarray(ends_uv, float) - start  # (S, 2)
    lo = cells[:, None, :].astype(float) - eps  # (C, 1, 2)
    hi = lo + 1.0 + 2 * eps
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - start) / d
        t2 = (hi - start) / d
    t_enter = np.where(d == 0, -np.inf, np.minimum(t1, t2))
    t_exit = np.where(d == 0, np.inf, np.maximum(t1, t2))
    parallel_outside = (d == 0) & ((start < lo) | (start > hi))
    t_lo = np.maximum(t_enter.max(axis=-1), 0.0)
    t_hi = np.minimum(t_exit.min(axis=-1), 1.0)
    hit = (t_lo <= t_hi) & ~parallel_outside.any(axis=-1)
    return hit.any(axis=1)


def _random_returns(rng, n, spec, far_fraction=0.3):
    half = spec.half_extent_m
    inside = rng.uniform(-half, half, (n, 2))
    far = rng.uniform(-3 * half, 3 * half, (n, 2))
    return np.where(rng.random((n, 1)) < far_fraction, far, inside)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("sensor", [(0.0, 0.0), (1.23, -0.41)])
def test_free_cells_lie_on_segments_and_crossed_cells_are_free(method, sensor):
    rng = np.random.default_rng(0)
    spec = DEFAULT
    points = _random_returns(rng, 150, spec)
    grid = sensor_grid_map(points, sensor, spec, method=method)
    start, ends = _to_uv(spec, sensor), _to_uv(spec, points)

    # Soundness: every FREE cell touches some sensor-to-return segment.
    free_cells = np.argwhere(grid == Cell.FREE)
    assert len(free_cells) > 500
    assert _segments_touch_cells(start, ends, free_cells).all()

    # Every return in the grid occupies its own cell (GridSpec.cell_of).
    rows, cols = spec.cell_of(points[:, 0], points[:, 1])
    inside = (rows >= 0) & (rows < spec.size) & (cols >= 0) & (cols < spec.size)
    assert (grid[rows[inside], cols[inside]] == Cell.OCCUPIED).all()
    assert (grid == Cell.OCCUPIED).sum() == len(set(zip(rows[inside], cols[inside], strict=True)))

    # Completeness: dense samples along each segment, away from cell boundaries and before
    # the return's cell, lie in FREE (or, hit by another return, OCCUPIED) cells.
    t = np.linspace(0.0, 1.0, 4001)
    samples = start + t[None, :, None] * (ends - start)[:, None, :]  # (S, T, 2)
    cell = np.floor(samples).astype(int)
    end_cell = np.floor(ends).astype(int)[:, None, :]
    frac = samples - np.floor(samples)
    interior = ((frac > 1e-6) & (frac < 1 - 1e-6)).all(axis=-1)
    in_grid = ((cell >= 0) & (cell < spec.size)).all(axis=-1)
    before_hit = ~(cell == end_cell).all(axis=-1)
    # Only samples before the segment first reaches the return's cell count.
    reached = np.cumsum(~before_hit, axis=1) > 0
    check = interior & in_grid & ~reached
    classes = grid[cell[check][:, 0], cell[check][:, 1]]
    assert np.isin(classes, [Cell.FREE, Cell.OCCUPIED]).all()


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("sensor_xy", [(0.0, 0.0), (0.05, 0.1)])
def test_single_return_straight_ahead_frees_one_column(method, sensor_xy):
    spec = DEFAULT
    target = (10.0, sensor_xy[1])
    grid = sensor_grid_map(np.array([target]), sensor_xy, spec, method=method)
    (i0,), (j0,) = spec.cell_of(np.array([sensor_xy[0]]), np.array([sensor_xy[1]]))
    (i1,), (j1,) = spec.cell_of(np.array([target[0]]), np.array([target[1]]))
    assert j1 == j0 and i1 < i0
    expected = np.full(spec.shape, Cell.OCCLUDED, np.uint8)
    expected[i1 + 1 : i0 + 1, j0] = Cell.FREE
    expected[i1, j1] = Cell.OCCUPIED
    np.testing.assert_array_equal(grid, expected)


@pytest.mark.parametrize("method", METHODS)
def test_return_outside_grid_frees_up_to_border(method):
    spec = DEFAULT
    grid = sensor_grid_map(np.array([[100.0, 0.0]]), (0.0, 0.0), spec, method=method)
    (i0,), (j0,) = spec.cell_of(np.array([0.0]), np.array([0.0]))
    expected = np.full(spec.shape, Cell.OCCLUDED, np.uint8)
    expected[: i0 + 1, j0] = Cell.FREE
    np.testing.assert_array_equal(grid, expected)
    assert not (grid == Cell.OCCUPIED).any()

    # Backwards and sideways, off the grid by far (no overflow), same shape of result.
    grid = sensor_grid_map(np.array([[0.0, -1e12]]), (0.0, 0.0), spec, method=method)
    assert (grid[i0, j0:] == Cell.FREE).all() and (grid == Cell.FREE).sum() == spec.size - j0


@pytest.mark.parametrize("method", METHODS)
def test_occupied_wins_over_free_in_any_order(method):
    spec = DEFAULT
    near, far = [5.0, 2.5], [15.0, 7.5]  # same ray from the origin, far one behind near one
    for points in ([near, far], [far, near]):
        grid = sensor_grid_map(np.array(points), (0.0, 0.0), spec, method=method)
        rows, cols = spec.cell_of(np.array([5.0, 15.0]), np.array([2.5, 7.5]))
        assert (grid[rows, cols] == Cell.OCCUPIED).all()


def test_ego_footprint_mask_and_ego_cells():
    spec = DEFAULT
    mask = ego_footprint_mask(spec)
    x, y = spec.cell_centers()
    inside = (x >= -0.8) & (x <= 4.371) & (y >= -1.0) & (y <= 1.0)
    np.testing.assert_array_equal(mask, inside)
    assert mask.sum() == 15 * 6  # centres x in -0.5 .. 4.17 (15), y in -0.83 .. 0.83 (6)

    rng = np.random.default_rng(3)
    points = _random_returns(rng, 300, spec)
    points = np.vstack([points, [[2.0, 0.5], [-0.5, -0.7]]])  # returns on the ego itself
    for method in METHODS:
        grid = sensor_grid_map(points, (1.5, 0.0), spec, ego_mask=mask, method=method)
        assert (grid[mask] == Cell.EGO).all()
        assert not (grid[~mask] == Cell.EGO).any()


@pytest.mark.parametrize("method", METHODS)
def test_returns_on_cell_boundaries_and_corners(method):
    spec = EXACT  # res 1 m, half 8 m: integer coordinates are exact cell boundaries
    # On a boundary the floor rule of GridSpec.cell_of decides the cell.
    points = np.array([[3.0, 0.5], [-2.0, -3.0], [5.0, 5.0], [0.5, -4.0]])
    grid = sensor_grid_map(points, (0.5, 0.5), spec, method=method)
    rows, cols = spec.cell_of(points[:, 0], points[:, 1])
    assert (grid[rows, cols] == Cell.OCCUPIED).all()
    # Deterministic: the same map for any order of the returns.
    for perm in ([3, 2, 1, 0], [1, 3, 0, 2]):
        np.testing.assert_array_equal(
            grid, sensor_grid_map(points[perm], (0.5, 0.5), spec, method=method)
        )

    # A ray exactly along the boundary y = 0 stays in the floor-rule column (y in (-1, 0]).
    grid = sensor_grid_map(np.array([[6.5, 0.0]]), (0.5, 0.0), spec, method=method)
    (j,) = spec.cell_of(np.array([0.0]), np.array([0.0]))[1]
    assert set(np.argwhere(grid != Cell.OCCLUDED)[:, 1]) == {j}

    # A diagonal exactly through cell corners, from a sensor on a corner: a 4-connected
    # staircase of cells that all touch the segment (one of the two cells beside each
    # corner is taken, by the row-first tie rule), ending in the return's cell.
    target = np.array([[5.5, 5.5]])
    grid = sensor_grid_map(target, (0.0, 0.0), spec, method=method)
    free = np.argwhere(grid == Cell.FREE)
    assert _segments_touch_cells(_to_uv(spec, (0.0, 0.0)), _to_uv(spec, target), free).all()
    path = sorted(map(tuple, free), key=lambda c: -(c[0] + c[1]))
    rows, cols = spec.cell_of(target[:, 0], target[:, 1])
    path.append((rows[0], cols[0]))
    steps = np.abs(np.diff(np.array(path), axis=0)).sum(axis=1)
    assert (steps[1:] == 1).all()  # after the sensor's own cell, 4-connected
    assert grid[rows[0], cols[0]] == Cell.OCCUPIED


def test_wedges_match_traversal_on_structured_and_random_returns():
    rng = np.random.default_rng(7)
    for spec in (EXACT, DEFAULT, GridSpec(size=15, resolution_m=0.5)):
        half, res = spec.half_extent_m, spec.resolution_m
        sensors = [(0.0, 0.0), (0.5 * res, 0.0), (0.0, 0.5 * res), (0.3 * res, 0.7 * res)]
        for sensor in sensors:
            for trial in range(40):
                n = int(rng.integers(1, 6))
                kind = trial % 4
                if kind == 0:  # lattice points: boundaries, corners, axis-aligned, diagonal
                    points = rng.integers(-2 * spec.size, 2 * spec.size, (n, 2)) * (res / 2)
                elif kind == 1:  # along an axis through the sensor
                    d = rng.choice([-1, 1]) * rng.integers(1, 3 * spec.size, n) * (res / 4)
                    zero = np.zeros(n)
                    points = np.array(sensor) + np.c_[(d, zero) if trial % 8 < 4 else (zero, d)]
                elif kind == 2:  # along a diagonal through the sensor
                    d = rng.integers(-2 * spec.size, 2 * spec.size, n) * (res / 2)
                    points = np.array(sensor) + np.c_[d, rng.choice([-1, 1], n) * d]
                else:
                    points = rng.uniform(-2 * half, 2 * half, (n, 2))
                a = sensor_grid_map(points, sensor, spec, method="wedges")
                b = sensor_grid_map(points, sensor, spec, method="traversal")
                np.testing.assert_array_equal(a, b, err_msg=f"{spec} {sensor} {points}")
    # Many random returns within 75 m, like the benchmark.
    r = 75.0 * np.sqrt(rng.random(20000))
    a = rng.uniform(-np.pi, np.pi, r.size)
    points = np.c_[r * np.cos(a), r * np.sin(a)]
    np.testing.assert_array_equal(
        sensor_grid_map(points, (1.1, 0.02), DEFAULT, method="wedges"),
        sensor_grid_map(points, (1.1, 0.02), DEFAULT, method="traversal"),
    )


def test_input_handling():
    spec = DEFAULT
    empty = sensor_grid_map(np.zeros((0, 2)), (0.0, 0.0), spec)
    assert empty.dtype == np.uint8 and empty.shape == spec.shape
    assert (empty == Cell.OCCLUDED).all()
    points = np.array([[5.0, 1.0], [np.nan, 2.0], [np.inf, 0.0]])
    np.testing.assert_array_equal(
        sensor_grid_map(points, (0.0, 0.0), spec), sensor_grid_map(points[:1], (0.0, 0.0), spec)
    )
    with pytest.raises(ValueError):
        sensor_grid_map(points[:1], (30.0, 0.0), spec)
    with pytest.raises(ValueError):
        sensor_grid_map(points[:1], (0.0, 0.0), spec, ego_mask=np.zeros((4, 4), bool))


# --------------------------------------------------------------------------- free space


@pytest.mark.parametrize("sensor", [(0.0, 0.0), (1.23, -0.41), (0.5, 0.5)])
def test_freeing_returns_agree_between_methods(sensor):
    rng = np.random.default_rng(5)
    spec = EXACT if sensor == (0.5, 0.5) else DEFAULT
    obstacles = _random_returns(rng, 400, spec)
    ground = _random_returns(rng, 3000, spec)
    # Boundary, corner and axis-aligned freeing returns are walked by the traversal.
    ground = np.vstack([ground, [[3.0, 0.5], [5.0, 5.0], [6.5, sensor[1]], list(sensor)]])
    grids = [
        sensor_grid_map(obstacles, sensor, spec, free_points_xy=ground, method=method)
        for method in METHODS
    ]
    np.testing.assert_array_equal(grids[0], grids[1])


@pytest.mark.parametrize("method", METHODS)
def test_ground_return_frees_its_own_cell_and_occupies_nothing(method):
    spec = DEFAULT
    target = np.array([[10.0, 0.0]])
    grid = sensor_grid_map(np.empty((0, 2)), (0.0, 0.0), spec, free_points_xy=target, method=method)
    (i0,), (j0,) = spec.cell_of(np.array([0.0]), np.array([0.0]))
    (i1,), _ = spec.cell_of(target[:, 0], target[:, 1])
    expected = np.full(spec.shape, Cell.OCCLUDED, np.uint8)
    expected[i1 : i0 + 1, j0] = Cell.FREE
    np.testing.assert_array_equal(grid, expected)

    # A ground return in the sensor's own cell frees that cell; an obstacle there does not.
    own = sensor_grid_map(np.empty((0, 2)), (0.0, 0.0), spec, free_points_xy=[[-0.05, -0.05]])
    assert own[i0, j0] == Cell.FREE and (own == Cell.FREE).sum() == 1


@pytest.mark.parametrize("method", METHODS)
def test_occupied_wins_over_a_ground_return_in_the_same_cell(method):
    spec = DEFAULT
    rng = np.random.default_rng(9)
    obstacles = _random_returns(rng, 300, spec, far_fraction=0.0)
    ground = obstacles + rng.uniform(-1e-3, 1e-3, obstacles.shape)  # same cells, mostly
    with_ground = sensor_grid_map(obstacles, (0.0, 0.0), spec, free_points_xy=ground, method=method)
    without = sensor_grid_map(obstacles, (0.0, 0.0), spec, method=method)
    rows, cols = spec.cell_of(obstacles[:, 0], obstacles[:, 1])
    assert (with_ground[rows, cols] == Cell.OCCUPIED).all()
    # Adding freeing returns only turns occluded cells free: occupied cells are the same.
    np.testing.assert_array_equal(with_ground == Cell.OCCUPIED, without == Cell.OCCUPIED)
    assert ((without == Cell.FREE) <= (with_ground == Cell.FREE)).all()


def test_border_rays_free_everything_without_obstacles_and_stop_at_a_wall():
    spec = DEFAULT
    mask = ego_footprint_mask(spec)
    empty = border_ray_grid_map(np.empty((0, 2)), (1.5, 0.0), spec, ego_mask=mask)
    assert (empty[~mask] == Cell.FREE).all() and (empty[mask] == Cell.EGO).all()

    # A wall across the whole grid at x = 10 m: free before it, occluded behind it.
    y = np.linspace(-spec.half_extent_m, spec.half_extent_m, 2000)
    wall = np.stack([np.full_like(y, 10.0), y], axis=1)
    grid = border_ray_grid_map(wall, (0.0, 0.0), spec)
    x, _ = spec.cell_centers()
    (wall_row,), _ = spec.cell_of(np.array([10.0]), np.array([0.0]))
    assert (grid[wall_row] == Cell.OCCUPIED).all()
    assert (grid[x > 10.0 + spec.resolution_m] == Cell.OCCLUDED).all()
    assert (grid[x < 10.0 - spec.resolution_m] == Cell.FREE).all()


def test_border_rays_match_the_predecessors_sampled_rays():
    """The predecessors sampled each border ray every 0.01 cells and stopped at the first
    occupied cell; the exact traversal differs only where sampling skips a corner cell."""
    spec = DEFAULT
    rng = np.random.default_rng(2)
    obstacles = _random_returns(rng, 150, spec, far_fraction=0.0)
    grid = border_ray_grid_map(obstacles, (0.0, 0.0), spec)
    size = spec.size
    occupied = grid == Cell.OCCUPIED
    sampled = np.zeros(spec.shape, bool)
    start = _to_uv(spec, np.zeros(2))
    border = [(0, k) for k in range(size)] + [(size - 1, k) for k in range(size)]
    border += [(k, 0) for k in range(size)] + [(k, size - 1) for k in range(size)]
    for i, j in border:
        end = np.array([i + 0.5, j + 0.5])
        steps = int(np.ceil(np.abs(end - start).max() / 0.01)) + 1
        cells = np.floor(start + np.linspace(0, 1, steps)[:, None] * (end - start)).astype(int)
        hit = occupied[cells[:, 0], cells[:, 1]]
        stop = np.argmax(hit) if hit.any() else len(cells)
        sampled[cells[:stop, 0], cells[:stop, 1]] = True
    exact_free = grid == Cell.FREE
    assert (exact_free != sampled).sum() <= 0.002 * size * size
    assert exact_free.sum() > 0.5 * size * size


@pytest.mark.parametrize("free_space", ["all_returns", "nonground_returns", "border_rays"])
def test_free_space_options_keep_the_same_occupied_cells(free_space):
    spec = DEFAULT
    rng = np.random.default_rng(4)
    obstacles = _random_returns(rng, 500, spec)
    ground = _random_returns(rng, 5000, spec)
    points = np.vstack([obstacles, ground, [[100.0, 100.0]]]).astype(np.float32)
    is_obstacle = np.arange(len(points)) < len(obstacles)
    is_ground = ~is_obstacle
    is_ground[-1] = False  # neither: ignored
    grid = sensor_grid_map_from_returns(
        points, is_obstacle, is_ground, (0.0, 0.0), spec, free_space=free_space
    )
    # float32 points give the cells of their float64 values (GridSpec.cell_of arithmetic).
    obstacles = points[is_obstacle].astype(np.float64)
    reference = sensor_grid_map(obstacles, (0.0, 0.0), spec)
    np.testing.assert_array_equal(grid == Cell.OCCUPIED, reference == Cell.OCCUPIED)
    if free_space == "all_returns":  # (border rays free more or less, with the clutter)
        assert (grid == Cell.FREE).sum() > (reference == Cell.FREE).sum()
        ground64 = points[is_ground].astype(np.float64)
        expected = sensor_grid_map(obstacles, (0.0, 0.0), spec, free_points_xy=ground64)
        np.testing.assert_array_equal(grid, expected)
    if free_space == "nonground_returns":
        np.testing.assert_array_equal(grid, reference)
    with pytest.raises(ValueError, match="free_space"):
        sensor_grid_map_from_returns(
            points, is_obstacle, is_ground, (0.0, 0.0), spec, free_space="rays"
        )
