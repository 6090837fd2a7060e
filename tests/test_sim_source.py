"""Simulated frame records: labels agree with the world, no ego returns, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from omegaconf import OmegaConf
from scratch import SHORT_SEGMENTS

from dynocc.config import validate_config
from dynocc.config.compose import compose_conf
from dynocc.data.frame import ObjectClass
from dynocc.data.sim.source import segment_seeds, simulate_segment
from dynocc.data.sim.world import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M
from dynocc.grids.labels import points_in_boxes

SMALL = [
    "data.sim.lidar.num_beams=32",
    "data.sim.lidar.azimuth_steps=512",
    "data.sim.frames_per_segment=12",
    "data.sim.world.warmup_s=10",
]


def _sim_cfg(extra: list[str] = ()):
    return OmegaConf.to_object(validate_config(compose_conf([*SMALL, *extra])).data.sim)


@pytest.fixture(scope="module")
def frames():
    return list(simulate_segment(_sim_cfg(), seed=0, index=0))


def test_frames_follow_the_record_contract(frames):
    assert len(frames) == 12
    for index, frame in enumerate(frames):
        frame.validate(where=f"frame {index}: ")
        assert frame.points.dtype == np.float32
        assert frame.timestamp_us == index * 100_000
    assert all(f.num_points > 1000 for f in frames)


def test_no_point_lies_inside_the_ego_vehicle(frames):
    for frame in frames:
        p = frame.points
        inside = (
            (p[:, 0] > EGO_FOOTPRINT_X_M[0])
            & (p[:, 0] < EGO_FOOTPRINT_X_M[1])
            & (p[:, 1] > EGO_FOOTPRINT_Y_M[0])
            & (p[:, 1] < EGO_FOOTPRINT_Y_M[1])
            & (p[:, 2] > 0.05)
            & (p[:, 2] < 2.0)
        )
        assert not inside.any()


def test_moving_flags_agree_with_actor_speeds(frames):
    sim = _sim_cfg()
    seen_moving = seen_stopped_vehicle = False
    for frame in frames:
        boxes = frame.boxes
        speed = np.linalg.norm(boxes.velocity[:, :2], axis=1)
        threshold = np.where(
            boxes.class_id == ObjectClass.VEHICLE,
            sim.moving_speed_vehicle_mps,
            sim.moving_speed_other_mps,
        )
        for track, box_speed, limit, class_id in zip(
            boxes.track_id, speed, threshold, boxes.class_id
        ):
            hits = frame.track_id == track
            if not hits.any():
                continue
            assert (frame.moving[hits] == (box_speed > limit)).all(), (
                f"track {track} at {box_speed:.2f} m/s"
            )
            seen_moving |= bool(box_speed > limit)
            seen_stopped_vehicle |= bool(class_id == ObjectClass.VEHICLE and box_speed < 0.01)
        assert not frame.moving[frame.track_id < 0].any(), (
            "static structures and terrain never move"
        )
        assert not (frame.ground & (frame.track_id >= 0)).any()
    assert seen_moving and seen_stopped_vehicle


def test_actor_returns_lie_in_their_boxes(frames):
    frame = frames[5]
    hit = frame.track_id >= 0
    box_of_point = points_in_boxes(
        frame.points[hit], frame.boxes, enlarge_m=0.4, height_margin_m=0.1
    )
    tracks = np.where(box_of_point >= 0, frame.boxes.track_id[np.maximum(box_of_point, 0)], -1)
    assert (tracks == frame.track_id[hit]).mean() > 0.97


def test_same_seed_same_sweeps_different_seed_differs(frames):
    again = list(
        simulate_segment(
            _sim_cfg(["data.sim.frames_per_segment=3", *SHORT_SEGMENTS]), seed=0, index=0
        )
    )
    for a, b in zip(frames[:3], again):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.pose, b.pose)
    other = next(
        iter(
            simulate_segment(
                _sim_cfg(["data.sim.frames_per_segment=2", *SHORT_SEGMENTS]), seed=1, index=0
            )
        )
    )
    assert other.points.shape != frames[0].points.shape or not np.array_equal(
        other.points, frames[0].points
    )
    assert segment_seeds(0, 0) != segment_seeds(0, 1) != segment_seeds(1, 0)
