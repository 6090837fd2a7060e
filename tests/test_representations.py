"""Per-segment preprocessing on hand-made frames: bad input, empty sweeps, known geometry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dynocc.config import validate_config
from dynocc.config.compose import compose_conf
from dynocc.data.frame import Frame, FrameError, Segment
from dynocc.grids import Cell
from dynocc.representations import segment_representations
from dynocc.stages.preprocess import representation_params


@pytest.fixture(scope="module")
def params():
    return representation_params(
        validate_config(compose_conf(["preprocess.rgm_offsets=[1]", "segmenter.rgm_offsets=[1]"]))
    )


def _pose(x: float = 0.0) -> np.ndarray:
    pose = np.eye(4)
    pose[0, 3] = x
    return pose


def _wall_frame(t: int, x_wall: float = 10.0, pose_x: float = 0.0) -> Frame:
    """Ground plane returns plus a wall across the road ``x_wall`` m ahead (vehicle frame);
    the wall hides the ground behind it (|y| <= 3 m beyond ``x_wall``)."""
    ys = np.linspace(-3, 3, 61)
    zs = np.linspace(0.3, 2.0, 12)
    wall = np.array([[x_wall, y, z] for y in ys for z in zs], np.float32)
    gx, gy = np.meshgrid(np.linspace(-15, 15, 61), np.linspace(-15, 15, 61))
    seen = ~((gx.ravel() > x_wall - 0.5) & (np.abs(gy.ravel()) <= 4.0))
    ground = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)[seen]
    ground = ground.astype(np.float32)
    points = np.concatenate([wall, ground])
    return Frame(
        timestamp_us=t * 100_000,
        points=points,
        pose=_pose(pose_x),
        sensor_origin=np.array([1.43, 0.0, 2.18]),
        ground=np.concatenate([np.zeros(len(wall), bool), np.ones(len(ground), bool)]),
        moving=np.zeros(len(points), bool),
    )


def _segment(frames: list[Frame], name: str = "seg") -> Segment:
    return Segment(name, "test", len(frames), lambda: iter(frames))


def test_wall_ahead_is_occupied_and_the_road_to_it_free(params):
    grids, stats = segment_representations(_segment([_wall_frame(0), _wall_frame(1)]), params)
    spec = params.spec
    row, col = spec.cell_of(10.0, 0.0)
    assert grids.sgm[0, row, col] == Cell.OCCUPIED
    front_row, _ = spec.cell_of(4.6, 0.0)
    assert (grids.sgm[0, row + 1 : front_row, col] == Cell.FREE).all()
    behind_row, _ = spec.cell_of(14.0, 0.0)
    assert grids.sgm[0, behind_row, col] == Cell.OCCLUDED
    assert stats.ground_fp == 0 and stats.ground_fn == 0
    assert not grids.rgm[1].any(), "a static wall seen twice from the same pose changes nothing"


def test_ground_returns_free_open_ground_only_with_all_returns(params):
    frames = [_wall_frame(0)]
    spec = params.spec
    side_row, side_col = spec.cell_of(5.0, 10.0)  # open ground beside the road
    occupied = {}
    for free_space in ("all_returns", "nonground_returns", "border_rays"):
        options = dataclasses.replace(params, free_space=free_space)
        grids, _ = segment_representations(_segment(frames), options)
        expected = Cell.OCCLUDED if free_space == "nonground_returns" else Cell.FREE
        assert grids.sgm[0, side_row, side_col] == expected, free_space
        occupied[free_space] = grids.sgm[0] == Cell.OCCUPIED
    np.testing.assert_array_equal(occupied["all_returns"], occupied["nonground_returns"])
    np.testing.assert_array_equal(occupied["all_returns"], occupied["border_rays"])


def test_nonfinite_points_are_dropped_and_counted(params, caplog):
    frame = _wall_frame(0)
    frame.points[:5] = np.nan
    frame.points[5] = [np.inf, 0, 0]
    grids, stats = segment_representations(_segment([frame]), params)
    assert stats.dropped_nonfinite == 6
    assert "dropped 6 non-finite points" in caplog.text
    assert (grids.sgm == Cell.OCCUPIED).any()


def test_empty_sweep_is_all_occluded_and_vacuous(params):
    empty = Frame(0, np.zeros((0, 3), np.float32), _pose(), np.array([1.43, 0, 2.18]))
    grids, _ = segment_representations(_segment([empty]), params)
    sgm = grids.sgm[0]
    assert set(np.unique(sgm)) == {Cell.OCCLUDED, Cell.EGO}
    not_ego = sgm != Cell.EGO
    assert (grids.eogm[0][:, not_ego] == 0).all()


@pytest.mark.parametrize(
    ("breaker", "message"),
    [
        (
            lambda f: setattr(f, "timestamp_us", 0),
            r"segment bad, frame 1: timestamp 0 us does not follow",
        ),
        (lambda f: setattr(f, "pose", None), r"segment bad, frame 1: pose is missing"),
        (
            lambda f: f.pose.__setitem__((0, 1), 0.5),
            r"segment bad, frame 1: pose is not a rigid transform",
        ),
        (
            lambda f: setattr(f, "points", f.points[:, :2]),
            r"segment bad, frame 1: points have shape",
        ),
    ],
)
def test_broken_frames_name_segment_and_frame(params, breaker, message):
    frames = [_wall_frame(0), _wall_frame(1)]
    breaker(frames[1])
    with pytest.raises(FrameError, match=message):
        segment_representations(_segment(frames, "bad"), params)
