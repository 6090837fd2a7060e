"""SemanticKITTI-layout loader: round trip, labels, poses from camera poses and Tr, clear
errors, and the preprocess stage on it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from dataset_writers import kitti_tr, simulated, write_kitti_sequence

from dynocc.config import ConfigError, validate_config
from dynocc.config.compose import compose_conf
from dynocc.data import semantickitti as K
from dynocc.data.sources import SourceError, has_dynamic_labels, open_segments
from dynocc.stages import preprocess
from dynocc.store import grids as store

SENSOR = (0.81, 0.0, 1.73)


@pytest.fixture(scope="module")
def sim():
    return simulated(4)


def test_round_trip_points_labels_and_poses(tmp_path, sim):
    frames, _ = sim
    write_kitti_sequence(tmp_path, "00", frames, SENSOR)
    (segment,) = K.open_segments(tmp_path, sensor_xyz_m=SENSOR)
    assert (
        segment.name == "semantickitti_00"
        and segment.num_frames == 4
        and has_dynamic_labels(segment)
    )
    loaded = list(segment)
    worst = 0.0
    for original, frame in zip(frames, loaded):
        frame.validate()
        assert frame.timestamp_us == original.timestamp_us
        worst = max(worst, float(np.abs(frame.points.astype(np.float64) - original.points).max()))
        np.testing.assert_array_equal(frame.ground, original.ground)
        np.testing.assert_array_equal(frame.moving, original.moving)
        np.testing.assert_array_equal(
            frame.track_id, np.where(original.track_id >= 0, original.track_id + 1, -1)
        )
        np.testing.assert_array_equal(frame.sensor_origin, SENSOR)
        np.testing.assert_allclose(frame.intensity, 0.3, rtol=1e-6)
        assert len(frame.boxes) == 0
        # World = the first scan's vehicle frame: poses agree up to that fixed change.
        expected = np.linalg.inv(frames[0].pose) @ original.pose
        np.testing.assert_allclose(frame.pose, expected, atol=1e-9)
    assert worst < 0.01, f"points differ by {worst} m"
    np.testing.assert_allclose(loaded[0].pose, np.eye(4), atol=1e-12)


def test_lidar_poses_are_conjugated_camera_poses():
    rng = np.random.default_rng(1)
    tr = kitti_tr()
    velo = np.tile(np.eye(4), (3, 1, 1))
    for k in range(1, 3):
        yaw, roll = rng.uniform(-np.pi, np.pi), rng.uniform(-0.1, 0.1)
        rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        rx = np.array(
            [[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]]
        )
        velo[k, :3, :3] = rz @ rx
        velo[k, :3, 3] = rng.normal(size=3) * 10
    camera = tr @ velo @ np.linalg.inv(tr)
    np.testing.assert_allclose(K.velodyne_from_camera_poses(camera, tr), velo, atol=1e-10)


def test_labels_are_optional(tmp_path, sim):
    frames, _ = sim
    write_kitti_sequence(tmp_path, "03", frames[:2], SENSOR, labels=False)
    write_kitti_sequence(tmp_path, "04", frames[:2], SENSOR)
    unlabelled, labelled = K.open_segments(tmp_path)
    assert not has_dynamic_labels(unlabelled) and has_dynamic_labels(labelled)
    frame = next(iter(unlabelled))
    assert frame.ground is None and frame.moving is None and frame.track_id is None
    ignored = K.open_segments(tmp_path, sequences=["04"], use_labels=False)[0]
    assert not has_dynamic_labels(ignored) and next(iter(ignored)).moving is None


def test_label_split_and_class_sets():
    labels = np.array([(7 << 16) | 252, 40, 48, (3 << 16) | 10, 1, 259], np.uint32)
    semantic, instance = K.split_labels(labels)
    np.testing.assert_array_equal(semantic, [252, 40, 48, 10, 1, 259])
    np.testing.assert_array_equal(instance, [7, 0, 0, 3, 0, 0])
    assert set(K.MOVING_CLASSES) == set(range(251, 260))
    assert set(K.GROUND_CLASSES) == {40, 44, 48, 49, 72}


def _damage(folder, kind):
    if kind == "bin_size":
        with open(folder / "velodyne" / "000001.bin", "ab") as handle:
            handle.write(b"\x00\x01\x02")
    elif kind == "label_length":
        path = folder / "labels" / "000002.label"
        path.write_bytes(path.read_bytes()[:-8])
    elif kind == "label_missing":
        (folder / "labels" / "000000.label").unlink()
    elif kind == "poses_count":
        lines = (folder / "poses.txt").read_text().splitlines()
        (folder / "poses.txt").write_text("\n".join(lines[:-1]) + "\n")
    elif kind == "poses_garbage":
        lines = (folder / "poses.txt").read_text().splitlines()
        lines[1] = "1 2 3 oops"
        (folder / "poses.txt").write_text("\n".join(lines) + "\n")
    elif kind == "no_tr":
        lines = (folder / "calib.txt").read_text().splitlines()
        (folder / "calib.txt").write_text(
            "\n".join(line for line in lines if not line.startswith("Tr")) + "\n"
        )
    elif kind == "no_times":
        (folder / "times.txt").unlink()


@pytest.mark.parametrize(
    ("kind", "message"),
    [
        ("bin_size", r"velodyne/000001\.bin: field 'velodyne' is \d+ bytes, not a multiple of 16"),
        (
            "label_length",
            r"labels/000002\.label: field 'labels' has \d+ uint32 entries, its scan has \d+ points",
        ),
        ("label_missing", r"labels/000000\.label: label file is missing"),
        ("poses_count", r"01/poses\.txt: 3 poses for 4 scans"),
        ("poses_garbage", r"01/poses\.txt: line 2 \(poses\) is not 12 numbers"),
        ("no_tr", r"01/calib\.txt: field 'Tr' is missing"),
        ("no_times", r"01/times\.txt: times file is missing"),
    ],
    ids=[
        "bin_size",
        "label_length",
        "label_missing",
        "poses_count",
        "poses_garbage",
        "no_tr",
        "no_times",
    ],
)
def test_bad_input_names_file_and_field_and_spares_other_sequences(tmp_path, sim, kind, message):
    frames, _ = sim
    bad = write_kitti_sequence(tmp_path, "01", frames, SENSOR)
    write_kitti_sequence(tmp_path, "02", frames[:2], SENSOR)
    _damage(bad, kind)
    broken, good = K.open_segments(tmp_path)
    assert broken.name == "semantickitti_01"
    with pytest.raises(SourceError, match=message):
        list(broken)
    assert len(list(good)) == 2


def test_sequence_selection_and_missing_root(tmp_path, sim):
    frames, _ = sim
    for name in ("07", "08"):
        write_kitti_sequence(tmp_path, name, frames[:1], SENSOR)
    cfg = validate_config(
        compose_conf(
            ["data=semantickitti", f"data.root={tmp_path}", "data.semantickitti.sequences=[8]"]
        )
    )
    assert [s.name for s in open_segments(cfg.data)] == ["semantickitti_08"]
    with pytest.raises(SourceError, match=r"sequence '09'"):
        K.open_segments(tmp_path, sequences=["09"])
    with pytest.raises(
        SourceError, match=r"nowhere/sequences: SemanticKITTI 'sequences' folder does not exist"
    ):
        K.open_segments(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match=r"data\.semantickitti\.sensor_xyz_m"):
        validate_config(
            compose_conf(["data=semantickitti", "data.semantickitti.sensor_xyz_m=[1.0]"])
        )


def test_preprocess_stage_on_kitti_layout_skips_and_reports_a_corrupt_sequence(workdir, sim):
    frames, _ = sim
    root = workdir / "kitti"
    for name in ("00", "01", "02"):
        write_kitti_sequence(root, name, frames, SENSOR, labels=name != "02")
    _damage(root / "sequences" / "01", "bin_size")
    cfg = compose_conf(
        [
            "data=semantickitti",
            f"data.root={root}",
            "preprocess.num_workers=1",
            "preprocess.figure_frame=1",
            "tracking.enabled=false",
        ]
    )
    metrics = preprocess.run(cfg)
    manifest = store.read_manifest(workdir / "data/grids/manifest.json")
    assert manifest["source"] == "semantickitti"
    entries = {s["name"]: s for s in manifest["segments"]}
    assert sorted(entries) == ["semantickitti_00", "semantickitti_02"]
    assert (
        entries["semantickitti_00"]["dynamic_labels"]
        and not entries["semantickitti_02"]["dynamic_labels"]
    )
    grids = store.read_segment_grids(workdir / "data/grids" / entries["semantickitti_00"]["file"])
    assert grids.sgm.shape == (4, 128, 128) and grids.dynamic_mask[1:].any()
    assert not store.read_segment_grids(
        workdir / "data/grids" / entries["semantickitti_02"]["file"]
    ).dynamic_mask.any()
    (skipped,) = metrics["skipped_segments"]
    assert (
        skipped["name"] == "semantickitti_01"
        and "velodyne/000001.bin" in skipped["error"]
        and "'velodyne'" in skipped["error"]
    )
    assert json.loads((workdir / "metrics/preprocess.json").read_text())["skipped_segments"] == [
        skipped
    ]
    # Ground labels give ground-removal precision and recall on real-layout data too.
    assert metrics["ground_precision"] > 0.8 and metrics["ground_recall"] > 0.8
