"""Frame records and the frame archive: round trip, contracts, crash safety."""

from __future__ import annotations

import numpy as np
import pytest

from dynocc.data import archive
from dynocc.data.frame import Boxes, Frame, FrameError, Segment, check_rigid


def _frame(rng: np.random.Generator, t: int, n: int) -> Frame:
    yaw = rng.uniform(-np.pi, np.pi)
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    pose[:3, 3] = rng.normal(size=3) * 100
    m = 3
    return Frame(
        timestamp_us=t * 100_000,
        points=rng.uniform(-70, 70, size=(n, 3)).astype(np.float32),
        pose=pose,
        sensor_origin=np.array([1.43, 0.0, 2.18]),
        boxes=Boxes(
            center=rng.normal(size=(m, 3)),
            size=rng.uniform(1, 5, size=(m, 3)),
            heading=rng.uniform(-3, 3, size=m),
            class_id=np.array([1, 2, 4], np.int8),
            track_id=np.array([7, 8, 9 + t]),
            velocity=rng.normal(size=(m, 3)),
        ),
        ground=rng.random(n) < 0.5,
        track_id=rng.integers(-1, 20, size=n),
        moving=rng.random(n) < 0.1,
    )


def _segment(frames: list[Frame]) -> Segment:
    return Segment("seg", "test", len(frames), lambda: iter(frames))


def test_round_trip_keeps_every_field(tmp_path):
    rng = np.random.default_rng(0)
    frames = [_frame(rng, t, n) for t, n in enumerate([100, 0, 57])]
    path = tmp_path / "seg.npz"
    archive.write_segment(_segment(frames), path, attrs={"fingerprint": "abc"})
    loaded = list(archive.read_segment(path))
    assert len(loaded) == 3
    for original, back in zip(frames, loaded):
        assert back.timestamp_us == original.timestamp_us
        np.testing.assert_allclose(
            back.points, original.points, atol=archive.POINT_QUANTUM_M / 2 + 1e-6
        )
        np.testing.assert_array_equal(back.pose, original.pose)
        np.testing.assert_array_equal(back.ground, original.ground)
        np.testing.assert_array_equal(back.moving, original.moving)
        np.testing.assert_array_equal(back.track_id, original.track_id)
        for name in ("center", "size", "heading", "class_id", "track_id", "velocity"):
            np.testing.assert_array_equal(getattr(back.boxes, name), getattr(original.boxes, name))
    assert archive.is_complete(path, "abc")
    assert not archive.is_complete(path, "other-config")


def test_far_points_fall_back_to_float32(tmp_path):
    rng = np.random.default_rng(1)
    frame = _frame(rng, 0, 10)
    frame.points[0] = [500.0, -300.0, 2.0]
    path = tmp_path / "far.npz"
    archive.write_segment(_segment([frame]), path)
    back = next(iter(archive.read_segment(path)))
    np.testing.assert_array_equal(back.points, frame.points)


def test_corrupt_archive_is_reported_and_not_complete(tmp_path):
    path = tmp_path / "bad.npz"
    path.write_bytes(b"not a zip file at all")
    assert not archive.is_complete(path)
    with pytest.raises(archive.ArchiveError, match="bad.npz"):
        archive.read_segment(path)


def test_failed_write_leaves_nothing(tmp_path):
    rng = np.random.default_rng(2)
    bad = _frame(rng, 0, 10)
    bad.points = bad.points[:, :2]
    with pytest.raises(FrameError, match="frame 0: points have shape"):
        archive.write_segment(_segment([bad]), tmp_path / "x.npz")
    assert list(tmp_path.iterdir()) == []


def test_frame_contract_names_the_problem():
    rng = np.random.default_rng(3)
    frame = _frame(rng, 0, 5)
    frame.ground = frame.ground[:3]
    with pytest.raises(FrameError, match="ground has shape"):
        frame.validate()
    shear = np.eye(4)
    shear[0, 1] = 0.3
    with pytest.raises(FrameError, match="not a rigid transform"):
        check_rigid(shear, "segment s, frame 4: ")
    with pytest.raises(FrameError, match="pose is missing"):
        check_rigid(None)
