"""Ground-truth motion in the store: backward flow and object ids on hand-built boxes with
known answers, the store round trip and format check, the window dataset's motion keys, and
a simulated segment whose flow matches its boxes' speeds."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dynocc.config import validate_config
from dynocc.config.compose import compose_conf
from dynocc.data.frame import Boxes, Frame, ObjectClass, Segment
from dynocc.data.sources import has_motion_labels
from dynocc.errors import StoreError
from dynocc.grids import GridSpec
from dynocc.grids.motion import backward_flow, box_cell_owner, frame_motion_labels
from dynocc.lit.predictor_data import SequenceDataset
from dynocc.representations import segment_representations
from dynocc.stages.preprocess import representation_params, store_identity
from dynocc.store.grids import (
    SegmentGrids,
    check_store,
    read_segment_grids,
    store_has_motion_labels,
    write_manifest,
    write_segment_grids,
)

SPEC = GridSpec()
ENLARGE_M = 0.4


def _boxes(centers, headings, track_ids, velocities=None, size=(4.0, 2.0, 1.5)) -> Boxes:
    m = len(track_ids)
    centers = np.array([[x, y, 0.8] for x, y in centers], np.float64)
    velocity = np.zeros((m, 3)) if velocities is None else np.array(velocities, np.float64)
    return Boxes(
        center=centers,
        size=np.tile(np.array(size, np.float64), (m, 1)),
        heading=np.array(headings, np.float64),
        class_id=np.full(m, ObjectClass.VEHICLE, np.int8),
        track_id=np.array(track_ids, np.int64),
        velocity=velocity,
    )


def _pose(x=0.0, y=0.0, yaw=0.0) -> np.ndarray:
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    pose[:2, 3] = x, y
    return pose


def _local(center, heading):
    """Cell centres in a box's frame, ``(H, W)`` each."""
    x, y = SPEC.cell_centers()
    dx, dy = x - center[0], y - center[1]
    c, s = np.cos(heading), np.sin(heading)
    return c * dx + s * dy, -s * dx + c * dy


def _cells_of(center, heading, size=(4.0, 2.0)):
    """``(H, W)`` bool: cell centres in the box enlarged by ``ENLARGE_M`` (one box alone)."""
    lx, ly = _local(center, heading)
    return (np.abs(lx) <= size[0] / 2 + ENLARGE_M / 2) & (np.abs(ly) <= size[1] / 2 + ENLARGE_M / 2)


def _flow(boxes_t, pose_t, boxes_prev, pose_prev, dt_s=0.1):
    owner = box_cell_owner(boxes_t, SPEC, ENLARGE_M)
    return backward_flow(boxes_t, pose_t, boxes_prev, pose_prev, owner, SPEC, dt_s), owner


def test_a_translating_box_gives_its_displacement_on_its_cells_and_zero_elsewhere():
    now = _boxes([(6.0, 2.0)], [0.3], [5])
    before = _boxes([(5.5, 1.8)], [0.3], [5])
    flow, owner = _flow(now, np.eye(4), before, np.eye(4))
    cells = _cells_of((6.0, 2.0), 0.3)
    assert flow.shape == (2, *SPEC.shape) and flow.dtype == np.float32
    assert ((owner == 0) == cells).all() and cells.sum() > 60
    np.testing.assert_allclose(flow[0][cells], -0.5, atol=1e-6)
    np.testing.assert_allclose(flow[1][cells], -0.2, atol=1e-6)
    assert (flow[:, ~cells] == 0).all()


def test_a_turning_box_gives_the_rigid_motion_of_each_cell():
    """The box turned 0.1 rad left about its centre: each point moved along a circle, so the
    backward flow at p is R(-0.1) (p - c) - (p - c), of length 2 |p - c| sin(0.05)."""
    center, turn = np.array([6.0, -3.0]), 0.1
    now = _boxes([center], [0.0], [9])
    before = _boxes([center], [-turn], [9])
    flow, _ = _flow(now, np.eye(4), before, np.eye(4))
    cells = _cells_of(center, 0.0)
    x, y = SPEC.cell_centers()
    dx, dy = x[cells] - center[0], y[cells] - center[1]
    c, s = np.cos(-turn), np.sin(-turn)
    np.testing.assert_allclose(flow[0][cells], c * dx - s * dy - dx, atol=1e-5)
    np.testing.assert_allclose(flow[1][cells], s * dx + c * dy - dy, atol=1e-5)
    length = np.hypot(flow[0][cells], flow[1][cells])
    np.testing.assert_allclose(length, 2 * np.hypot(dx, dy) * np.sin(turn / 2), atol=1e-5)


def _in_vehicle(world_xy, world_heading, pose):
    """A world box centre and heading in the vehicle frame of ``pose``."""
    yaw = np.arctan2(pose[1, 0], pose[0, 0])
    c, s = np.cos(-yaw), np.sin(-yaw)
    d = np.asarray(world_xy) - pose[:2, 3]
    return (c * d[0] - s * d[1], s * d[0] + c * d[1]), world_heading - yaw


def test_ego_motion_is_removed():
    """The ego drives 1.2 m and turns 0.15 rad: a parked car has no flow, a car moving
    1 m along world x has the backward flow (-1, 0) in the current frame's axes."""
    pose_prev, pose_t = _pose(0.0, 0.0, 0.0), _pose(1.2, 0.1, 0.15)
    parked, mover = ((10.0, 4.0), 0.4), ((8.0, -5.0), 0.0)
    moved = ((9.0, -5.0), 0.0)
    now = _boxes(
        [_in_vehicle(*parked, pose_t)[0], _in_vehicle(*moved, pose_t)[0]],
        [_in_vehicle(*parked, pose_t)[1], _in_vehicle(*moved, pose_t)[1]],
        [1, 2],
    )
    before = _boxes(
        [_in_vehicle(*parked, pose_prev)[0], _in_vehicle(*mover, pose_prev)[0]],
        [_in_vehicle(*parked, pose_prev)[1], _in_vehicle(*mover, pose_prev)[1]],
        [1, 2],
    )
    flow, owner = _flow(now, pose_t, before, pose_prev)
    assert (owner == 0).sum() > 40 and (owner == 1).sum() > 40
    np.testing.assert_allclose(flow[:, owner == 0], 0.0, atol=1e-5)
    expected = np.array([-np.cos(-0.15), -np.sin(-0.15)])  # world (-1, 0) in frame t axes
    moving = flow[:, owner == 1]
    np.testing.assert_allclose(moving, np.broadcast_to(expected[:, None], moving.shape), atol=1e-5)


def test_without_a_predecessor_the_velocity_gives_the_flow():
    now = _boxes([(6.0, 2.0), (-8.0, 5.0)], [0.0, 1.0], [3, 4], [[5.0, -1.0, 0.0], [0.0, 2.0, 0]])
    other_track = _boxes([(6.0, 2.0)], [0.0], [99])
    for before in (None, other_track):
        flow, owner = _flow(now, np.eye(4), before, None if before is None else np.eye(4), 0.1)
        np.testing.assert_allclose(flow[:, owner == 0].T, [[-0.5, 0.1]] * (owner == 0).sum())
        np.testing.assert_allclose(flow[:, owner == 1].T, [[0.0, -0.2]] * (owner == 1).sum())
    # The first frame of a segment: the frame period of the caller.
    frame = Frame(0, np.zeros((0, 3), np.float32), np.eye(4), np.zeros(3), now)
    flow, _ = frame_motion_labels(frame, None, SPEC, ENLARGE_M, dt_s=0.05)
    np.testing.assert_allclose(flow[:, owner == 0].T, [[-0.25, 0.05]] * (owner == 0).sum())


def test_an_unknown_velocity_gives_nan_on_that_box_only():
    now = _boxes([(6.0, 2.0), (-8.0, 5.0)], [0.0, 0.0], [3, 4], [[np.nan] * 3, [1.0, 0.0, 0.0]])
    flow, owner = _flow(now, np.eye(4), None, None)
    assert np.isnan(flow[:, owner == 0]).all()
    np.testing.assert_allclose(flow[:, owner == 1].T, [[-0.1, 0.0]] * (owner == 1).sum())
    assert (flow[:, owner < 0] == 0).all(), "no NaN off objects"


def test_object_ids_are_the_track_ids():
    big = 2**40 + 17
    now = _boxes([(6.0, 2.0), (-8.0, 5.0), (0.0, -12.0)], [0.0, 0.5, 0.0], [7, 42, big])
    frame = Frame(100_000, np.zeros((0, 3), np.float32), np.eye(4), np.zeros(3), now)
    previous = Frame(0, np.zeros((0, 3), np.float32), np.eye(4), np.zeros(3), now)
    flow, ids = frame_motion_labels(frame, previous, SPEC, ENLARGE_M)
    assert ids.dtype == np.int32 and ids.shape == SPEC.shape
    assert ((ids == 7) == _cells_of((6.0, 2.0), 0.0)).all()
    assert ((ids == 42) == _cells_of((-8.0, 5.0), 0.5)).all()
    assert ((ids == 17) == _cells_of((0.0, -12.0), 0.0)).all(), "low 31 bits of a long id"
    assert set(np.unique(ids)) == {-1, 7, 17, 42}
    assert np.abs(flow).max() < 1e-6, "boxes that did not move"


# ------------------------------------------------------------------------- store and dataset


@pytest.fixture(scope="module")
def params():
    return representation_params(validate_config(compose_conf([])))


def _ground_frame(t: int, boxes: Boxes) -> Frame:
    gx, gy = np.meshgrid(np.linspace(-15, 15, 31), np.linspace(-15, 15, 31))
    ground = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    wall = np.array([[boxes.center[0, 0], y, 1.0] for y in np.linspace(-0.9, 0.9, 7)])
    points = np.concatenate([ground, wall]).astype(np.float32)
    return Frame(
        timestamp_us=t * 100_000,
        points=points,
        pose=_pose(0.5 * t),
        sensor_origin=np.array([1.43, 0.0, 2.18]),
        boxes=boxes,
        ground=np.r_[np.ones(len(ground), bool), np.zeros(len(wall), bool)],
        moving=np.r_[np.zeros(len(ground), bool), np.ones(len(wall), bool)],
    )


def _car_segment(source: str, frames: int = 3) -> Segment:
    """The ego drives 0.5 m per frame; a car 8 m ahead in the world drives 1.5 m per frame
    (15 m/s), so it gains 1 m per frame in the vehicle frame."""
    records = [
        _ground_frame(t, _boxes([(8.0 + t, 0.0)], [0.0], [11], [[15.0, 0.0, 0.0]]))
        for t in range(frames)
    ]
    return Segment(f"car_{source}", source, frames, lambda: iter(records))


def test_segment_representations_store_round_trip(params, tmp_path):
    segment = _car_segment("sim")
    assert has_motion_labels(segment)
    grids, stats = segment_representations(segment, params)
    assert grids.motion_labels and stats.seconds["motion"] > 0
    path = tmp_path / "car.npz"
    write_segment_grids(path, grids)
    back = read_segment_grids(path)
    assert back.flow.dtype == np.float16 and back.flow.shape == (3, 2, *SPEC.shape)
    assert back.object_id.dtype == np.int32 and back.object_id.shape == (3, *SPEC.shape)
    assert back.motion_labels is True
    np.testing.assert_array_equal(back.object_id, grids.object_id)
    np.testing.assert_array_equal(back.flow, grids.flow)
    for t in range(3):
        car = back.object_id[t] == 11
        assert car.sum() > 60 and (back.object_id[t][~car] == -1).all()
        # -1.5 m of motion over ground per frame (the first frame: from its velocity).
        np.testing.assert_allclose(back.flow[t, 0][car], -1.5, atol=2e-3)
        np.testing.assert_allclose(back.flow[t, 1][car], 0.0, atol=2e-3)


def test_sources_without_boxes_store_unknown_motion(params, tmp_path):
    segment = _car_segment("semantickitti", frames=2)
    assert not has_motion_labels(segment)
    grids, stats = segment_representations(segment, params)
    assert not grids.motion_labels and stats.seconds["motion"] == 0
    assert np.isnan(grids.flow).all() and (grids.object_id == -1).all()
    write_segment_grids(tmp_path / "kitti.npz", grids)
    back = read_segment_grids(tmp_path / "kitti.npz")
    assert back.motion_labels is False and np.isnan(back.flow).all()
    assert back.object_id.dtype == np.int32 and (back.object_id == -1).all()


def test_an_old_format_store_is_refused(tmp_path):
    identity = store_identity(validate_config(compose_conf([])))
    assert identity["format"] == 2
    old = {key: value for key, value in identity.items() if key != "format"}
    write_manifest(tmp_path / "manifest.json", [], extra={"made_with": old})
    with pytest.raises(StoreError, match=r"format=None, this configuration has 2: re-run"):
        check_store(tmp_path, identity, verify_files=False)
    # A file without the new members does not read as a segment either.
    grids = SegmentGrids(
        name="old",
        timestamps_us=np.zeros(1, np.int64),
        poses=np.eye(4)[None],
        sgm=np.zeros((1, 4, 8), np.uint8),
        eogm=np.zeros((1, 2, 4, 8), np.float16),
        dynamic_mask=np.zeros((1, 4, 8), bool),
        rgm=np.zeros((1, 1, 4, 8), np.uint8),
        rgm_offsets=np.array([1]),
        rgm_valid=np.ones((1, 1), bool),
        resolution_m=1 / 3,
    )
    write_segment_grids(tmp_path / "new.npz", grids)
    with np.load(tmp_path / "new.npz") as data:
        members = {
            k: data[k] for k in data.files if k not in ("flow", "object_id", "motion_labels")
        }
    np.savez_compressed(tmp_path / "old.npz", **members)
    with pytest.raises(StoreError, match="old.npz"):
        read_segment_grids(tmp_path / "old.npz")


def test_store_has_motion_labels_needs_every_segment():
    assert store_has_motion_labels({"segments": [{"motion_labels": True}] * 2})
    assert not store_has_motion_labels({"segments": [{"motion_labels": True}, {}]})
    assert not store_has_motion_labels({"segments": []})


def test_the_window_dataset_carries_motion_only_when_asked(params, tmp_path):
    segment = _car_segment("sim", frames=4)
    grids, _ = segment_representations(segment, params)
    write_segment_grids(tmp_path / "segments" / "car.npz", grids)
    entry = {"name": "car", "file": "segments/car.npz", "frames": 4, "split": "test"}
    write_manifest(tmp_path / "manifest.json", [{**entry, "motion_labels": True}])
    plain = SequenceDataset(tmp_path, "test", window=4)[0]
    item = SequenceDataset(tmp_path, "test", window=4, motion=True)[0]
    assert not {"sgm", "flow", "object_id", "motion_labels"} & set(plain)
    for key, value in plain.items():
        same = torch.equal(value, item[key]) if torch.is_tensor(value) else value == item[key]
        assert same, key
    assert item["sgm"].dtype == torch.uint8 and item["sgm"].shape == (4, *SPEC.shape)
    assert item["flow"].dtype == torch.float32 and item["flow"].shape == (4, 2, *SPEC.shape)
    assert item["object_id"].dtype == torch.int32 and item["object_id"].shape == (4, *SPEC.shape)
    assert item["motion_labels"].dtype == torch.bool and item["motion_labels"].shape == ()
    np.testing.assert_array_equal(item["object_id"].numpy(), grids.object_id)
    batch = torch.utils.data.default_collate([item, item])
    assert batch["flow"].shape == (2, 4, 2, *SPEC.shape) and batch["motion_labels"].tolist() == [
        True,
        True,
    ]
    assert json.loads((tmp_path / "manifest.json").read_text())["segments"][0]["motion_labels"]


# ------------------------------------------------------------------------- simulated segment


def test_simulated_movers_flow_at_their_box_speed():
    """The simulator's boxes carry their velocity: a mover's backward flow over its cells
    has, in the median, the length speed * dt (the speed changes little in 0.1 s)."""
    from omegaconf import OmegaConf

    from dynocc.data.sim.source import simulate_segment
    from dynocc.grids.labels import frame_box_is_dynamic

    small = [
        "data.sim.lidar.num_beams=16",
        "data.sim.lidar.azimuth_steps=256",
        "data.sim.frames_per_segment=8",
        "data.sim.world.warmup_s=10",
    ]
    sim = OmegaConf.to_object(validate_config(compose_conf(small)).data.sim)
    frames = list(simulate_segment(sim, seed=0, index=0))
    checked = 0
    for t in range(1, len(frames)):
        frame, previous = frames[t], frames[t - 1]
        flow, ids = frame_motion_labels(frame, previous, SPEC, ENLARGE_M)
        dynamic = frame_box_is_dynamic(frame, previous)
        dt = (frame.timestamp_us - previous.timestamp_us) * 1e-6
        for k in np.flatnonzero(dynamic):
            cells = ids == frame.boxes.track_id[k]
            if cells.sum() < 4:
                continue
            length = np.median(np.hypot(flow[0][cells], flow[1][cells]))
            expected = np.hypot(*frame.boxes.velocity[k, :2]) * dt
            assert length == pytest.approx(expected, rel=0.1, abs=0.02)
            checked += 1
        static = ~dynamic
        for k in np.flatnonzero(static):
            cells = ids == frame.boxes.track_id[k]
            assert np.all(np.hypot(flow[0][cells], flow[1][cells]) < 0.15), "static boxes"
    assert checked >= 3
