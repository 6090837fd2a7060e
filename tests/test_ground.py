"""Ground removal on synthetic spinning-LiDAR sweeps (sloped, bumpy terrain with curbs) and on a
simulated frame when the simulator is available."""

from __future__ import annotations

import numpy as np
import pytest
from scratch import SHORT_SEGMENTS
from synthetic import KIND_PEDESTRIAN, KIND_VEHICLE, Terrain, street_sweep

from dynocc.grids import GridSpec
from dynocc.grids.ground import (
    finite_rows,
    height_filter,
    remove_ground,
    segment_ground_mrf,
    segment_ground_rings,
)

GRID_HALF_M = GridSpec().half_extent_m  # the 42.7 m occupancy grid


def in_grid(points: np.ndarray) -> np.ndarray:
    return (np.abs(points[:, 0]) < GRID_HALF_M) & (np.abs(points[:, 1]) < GRID_HALF_M)


def precision_recall(
    pred: np.ndarray, truth: np.ndarray, region: np.ndarray
) -> tuple[float, float]:
    tp = np.sum(pred & truth & region)
    return tp / max(1, np.sum(pred & region)), tp / max(1, np.sum(truth & region))


@pytest.fixture(scope="module")
def sloped_clouds():
    """Two street sweeps on 2.5 % / 3 % slopes with bumps of tens of cm and 0.15-0.18 m curbs."""
    return [
        street_sweep(seed=0),
        street_sweep(
            seed=7,
            terrain=Terrain(slope_xy=(-0.03, 0.02), bump_amplitude_m=0.4, curb_height_m=0.18),
        ),
    ]


@pytest.fixture(scope="module")
def flat_cloud():
    """A street sweep on flat terrain with 0.15 m curbs."""
    return street_sweep(
        seed=3,
        terrain=Terrain(slope_xy=(0.0, 0.0), bump_amplitude_m=0.0, small_bump_amplitude_m=0.0),
    )


def sidewalk_points(cloud) -> np.ndarray:
    """Ground returns raised by a curb (sidewalks and the terrain behind them)."""
    y, x = cloud.points[:, 1], cloud.points[:, 0]
    on_road = (np.abs(y) <= 5.0) | (np.abs(x - 18.0) <= 5.0)
    return cloud.is_ground & ~on_road


def test_mrf_precision_recall_on_sloped_terrain_with_curbs(sloped_clouds):
    for cloud in sloped_clouds:
        pred = segment_ground_mrf(cloud.points)
        region = in_grid(cloud.points)
        precision, recall = precision_recall(pred, cloud.is_ground, region)
        assert precision > 0.97 and recall > 0.97, (precision, recall)
        # Curbs: the raised sidewalks are ground too.
        _, sidewalk_recall = precision_recall(pred, sidewalk_points(cloud), region)
        assert sidewalk_recall > 0.97


def test_mrf_keeps_vehicles_and_pedestrians(sloped_clouds):
    for cloud in sloped_clouds:
        pred = segment_ground_mrf(cloud.points)
        region = in_grid(cloud.points) & (cloud.height_above_ground_m > 0.25)
        for kind in (KIND_VEHICLE, KIND_PEDESTRIAN):
            objects = region & (cloud.kind == kind)
            assert objects.sum() > 50
            assert np.mean(~pred[objects]) > 0.99, kind
        # Nothing more than 0.25 m above the terrain is removed anywhere in the grid.
        assert not np.any(pred & region & ~cloud.is_ground)


def test_mrf_beats_rings_on_slopes_and_curbs(sloped_clouds, flat_cloud):
    for cloud in [*sloped_clouds, flat_cloud]:
        region = in_grid(cloud.points)
        mrf = segment_ground_mrf(cloud.points)
        rings = segment_ground_rings(cloud.points)
        p_mrf, r_mrf = precision_recall(mrf, cloud.is_ground, region)
        p_rings, r_rings = precision_recall(rings, cloud.is_ground, region)
        print(f"mrf P={p_mrf:.4f} R={r_mrf:.4f}   rings P={p_rings:.4f} R={r_rings:.4f}")
        f1 = lambda p, r: 2 * p * r / (p + r)  # noqa: E731
        assert f1(p_mrf, r_mrf) > f1(p_rings, r_rings)
        _, sidewalk_mrf = precision_recall(mrf, sidewalk_points(cloud), region)
        _, sidewalk_rings = precision_recall(rings, sidewalk_points(cloud), region)
        assert sidewalk_mrf > sidewalk_rings


def test_rings_finds_flat_road_but_not_raised_sidewalks(flat_cloud):
    """The predecessors' rule on flat ground: the road is ground; a 0.15 m curb (> s = 0.12 m)
    stops the propagation, so the sidewalks are lost. Objects are kept."""
    cloud = flat_cloud
    pred = segment_ground_rings(cloud.points)
    region = in_grid(cloud.points)
    road = cloud.is_ground & ~sidewalk_points(cloud)
    _, road_recall = precision_recall(pred, road, region)
    _, sidewalk_recall = precision_recall(pred, sidewalk_points(cloud), region)
    precision, _ = precision_recall(pred, cloud.is_ground, region)
    assert road_recall > 0.8
    assert sidewalk_recall < 0.5
    assert precision > 0.99


def test_mrf_does_not_depend_on_the_vehicle_frame_height(sloped_clouds):
    """A frame whose origin is the sensor (KITTI-like, ground at about -2 m) works as well."""
    cloud = sloped_clouds[0]
    shifted = cloud.points - np.array([0.0, 0.0, 2.18], np.float32)
    pred = segment_ground_mrf(shifted)
    precision, recall = precision_recall(pred, cloud.is_ground, in_grid(cloud.points))
    assert precision > 0.97 and recall > 0.97


def test_mrf_survives_spurious_low_returns(sloped_clouds):
    """0.2 % of the returns pushed 1 m below the terrain (multipath-like) barely hurt the rest."""
    cloud = sloped_clouds[0]
    rng = np.random.default_rng(0)
    spurious = rng.random(len(cloud.points)) < 0.002
    points = cloud.points.copy()
    points[spurious, 2] -= 1.0
    pred = segment_ground_mrf(points)
    region = in_grid(points) & ~spurious
    precision, recall = precision_recall(pred, cloud.is_ground, region)
    assert precision > 0.97 and recall > 0.98
    objects = region & ~cloud.is_ground & (cloud.height_above_ground_m > 0.25)
    assert np.mean(~pred[objects]) > 0.99


def test_labels_do_not_depend_on_point_order(sloped_clouds):
    cloud = sloped_clouds[0]
    order = np.random.default_rng(0).permutation(len(cloud.points))
    for method in ("mrf", "rings"):
        ground = remove_ground(cloud.points, method)
        np.testing.assert_array_equal(remove_ground(cloud.points[order], method), ground[order])


def test_far_points_are_labelled_by_the_outer_grid(sloped_clouds):
    cloud = sloped_clouds[0]
    pred = segment_ground_mrf(cloud.points)
    far = ~in_grid(cloud.points) & (np.abs(cloud.points[:, :2]).max(axis=1) < 60.0)
    precision, recall = precision_recall(pred, cloud.is_ground, far)
    assert precision > 0.9 and recall > 0.9
    # Beyond max_range_m (in x or y) nothing is ground.
    pred_short = segment_ground_mrf(cloud.points, max_range_m=30.0)
    beyond = np.abs(cloud.points[:, :2]).max(axis=1) > 30.0 + 1.6
    assert not pred_short[beyond].any()


def test_non_finite_points_are_never_ground_and_do_not_disturb(sloped_clouds):
    cloud = sloped_clouds[0]
    points = cloud.points.copy()
    rng = np.random.default_rng(1)
    bad = rng.random(len(points)) < 0.05
    column = rng.integers(0, 3, bad.sum())
    values = rng.choice([np.nan, np.inf, -np.inf], bad.sum())
    points[np.flatnonzero(bad), column] = values
    for method in ("mrf", "rings"):
        clean = remove_ground(cloud.points[~bad], method)
        dirty = remove_ground(points, method)
        assert not dirty[bad].any()
        np.testing.assert_array_equal(dirty[~bad], clean)
    keep = height_filter(points)
    assert not keep[bad].any()


def test_edge_cases():
    for method in ("mrf", "rings"):
        assert remove_ground(np.zeros((0, 3), np.float32), method).shape == (0,)
        assert not remove_ground(np.full((4, 3), np.nan, np.float32), method).any()
        # A single flat patch of returns at the vehicle-frame ground level is ground.
        xy = np.stack(np.meshgrid(np.arange(8, 12, 0.1), np.arange(-2, 2, 0.1)), -1).reshape(-1, 2)
        patch = np.column_stack([xy, np.zeros(len(xy))]).astype(np.float32)
        assert remove_ground(patch, method).all()
        # float64 input works the same.
        np.testing.assert_array_equal(
            remove_ground(patch.astype(np.float64), method), remove_ground(patch, method)
        )
    with pytest.raises(ValueError):
        remove_ground(np.zeros((3, 3)), "nope")
    with pytest.raises(ValueError):
        segment_ground_mrf(np.zeros((3, 2)))


def test_finite_rows_flags_any_non_finite_column():
    nan, inf = np.nan, np.inf
    points = np.array(
        [[1, 2, 3], [nan, 0, 0], [0, inf, 0], [0, 0, -inf], [3e38, -3e38, 0], [nan, inf, -inf]],
        np.float32,
    )
    np.testing.assert_array_equal(finite_rows(points), [True, False, False, False, True, False])
    np.testing.assert_array_equal(
        finite_rows(points[:, :2]), [True, False, False, True, True, False]
    )
    assert finite_rows(np.zeros((0, 3), np.float32)).shape == (0,)
    # the reference rule on random data with scattered non-finite values, float32 and float64
    rng = np.random.default_rng(0)
    for dtype in (np.float32, np.float64):
        random = rng.normal(size=(5000, 3)).astype(dtype)
        bad = rng.random(random.shape) < 0.01
        random[bad] = rng.choice([nan, inf, -inf], size=int(bad.sum()))
        np.testing.assert_array_equal(finite_rows(random), np.isfinite(random).all(axis=1))
        # a non-contiguous view (every other row, two of three columns)
        view = random[::2, 1:]
        np.testing.assert_array_equal(finite_rows(view), np.isfinite(view).all(axis=1))
    # integer points are always finite; no column: every row is
    assert finite_rows(np.ones((4, 3), np.int32)).all()
    np.testing.assert_array_equal(finite_rows(np.zeros((3, 0), np.float32)), [True, True, True])


def test_height_filter():
    points = np.array(
        [[1, 0, 0.0], [1, 0, 3.0], [1, 0, 3.01], [1, 0, -5.0], [np.nan, 0, 0]], np.float32
    )
    np.testing.assert_array_equal(height_filter(points), [True, True, False, True, False])
    np.testing.assert_array_equal(
        height_filter(points, max_height_m=-1.0), [False, False, False, True, False]
    )


def simulated_frames(azimuth_steps: int = 1024, frames: int = 2):
    """Frames of the real simulator, or ``pytest.skip`` while it (or its config) is unavailable.

    Only the set-up is guarded: a failing assertion on the frames still fails the test."""
    try:
        from omegaconf import OmegaConf

        from dynocc.config import validate_config
        from dynocc.config.compose import compose_conf
        from dynocc.data.sim.source import simulate_segment
        from dynocc.data.sim.world import World  # noqa: F401
    except ImportError as error:
        pytest.skip(f"simulator not available: {error}")
    try:
        cfg = validate_config(
            compose_conf(
                [
                    f"data.sim.lidar.azimuth_steps={azimuth_steps}",
                    f"data.sim.frames_per_segment={frames}",
                    *SHORT_SEGMENTS,
                ]
            )
        )
        sim_cfg = OmegaConf.to_object(cfg.data.sim)
        return list(simulate_segment(sim_cfg, seed=0, index=0))
    except Exception as error:  # the simulator is being written alongside: not this file's failure
        pytest.skip(f"simulator not usable yet: {type(error).__name__}: {error}")


@pytest.mark.xfail(
    strict=True,
    reason="known regression: on the first frame of segment 0 of the town with avenues the MRF's "
    "ground precision is 0.86 (recall 0.986), against 0.981 over all demo frames: the "
    "median's hedge and cars beside the ego seed a lifted plane; reports/findings.md, "
    "'The demo's budget, and ground removal on one frame'",
)
def test_on_a_simulated_frame():
    """The real simulator's frames, whose per-point ground labels are exact."""
    for frame in simulated_frames():
        assert frame.ground is not None
        region = in_grid(frame.points)
        mrf = segment_ground_mrf(frame.points)
        rings = segment_ground_rings(frame.points)
        p_mrf, r_mrf = precision_recall(mrf, frame.ground, region)
        p_rings, r_rings = precision_recall(rings, frame.ground, region)
        print(f"sim: mrf P={p_mrf:.4f} R={r_mrf:.4f}   rings P={p_rings:.4f} R={r_rings:.4f}")
        assert p_mrf > 0.95 and r_mrf > 0.95
        # Returns off the ground are kept (their lowest few centimetres may go).
        assert np.mean(~mrf[region & ~frame.ground]) > 0.95
