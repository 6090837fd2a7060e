"""The folder-of-scans source: .bin / .pcd / .ply files, scan times, poses from a file or
by LiDAR odometry (KISS-ICP) on simulated scans whose poses are withheld."""

from __future__ import annotations

import numpy as np
import pytest
from omegaconf import OmegaConf

from dynocc.config import ConfigError, validate_config
from dynocc.config.compose import compose_conf
from dynocc.data.scans import read_scan, scan_times
from dynocc.data.sim.source import simulate_segment
from dynocc.data.sources import SourceError, has_dynamic_labels, open_segments
from dynocc.stages import preprocess
from dynocc.store import grids as store

MOUNT = (1.0, 0.0, 1.8)


def _points(n: int = 500, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-40.0, 40.0, (n, 3)).astype(np.float32)
    return xyz, rng.uniform(0.0, 1.0, n).astype(np.float32)


# --------------------------------------------------------------------------------------
# Writers of the three formats, each following the format's specification


def write_bin(path, xyz, intensity):
    np.column_stack([xyz, intensity]).astype("<f4").tofile(path)


def write_pcd(path, xyz, intensity, binary: bool, extra_ring: bool = False):
    """PCD 0.7 with FIELDS x y z intensity [ring (U2) time (F8)], ascii or binary."""
    n = len(xyz)
    fields = [("x", "F", 4), ("y", "F", 4), ("z", "F", 4), ("intensity", "F", 4)]
    if extra_ring:
        fields += [("ring", "U", 2), ("time", "F", 8)]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(f[0] for f in fields)}\nSIZE {' '.join(str(f[2]) for f in fields)}\n"
        f"TYPE {' '.join(f[1] for f in fields)}\nCOUNT {' '.join('1' for _ in fields)}\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
        f"DATA {'binary' if binary else 'ascii'}\n"
    )
    codes = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 2): "<u2"}
    records = np.zeros(n, dtype=[(name, codes[(t, s)]) for name, t, s in fields])
    records["x"], records["y"], records["z"], records["intensity"] = (*xyz.T, intensity)
    if extra_ring:
        records["ring"] = np.arange(n) % 32
        records["time"] = np.linspace(0.0, 0.1, n)
    with open(path, "wb") as out:
        out.write(header.encode())
        if binary:
            out.write(records.tobytes())
        else:
            for row in records:
                out.write((" ".join(f"{float(v):.9g}" for v in row) + "\n").encode())


def write_ply(path, xyz, intensity, encoding: str):
    """PLY with a vertex element (x y z intensity) and a face element after it."""
    n = len(xyz)
    header = (
        f"ply\nformat {encoding} 1.0\ncomment written by a test\nelement vertex {n}\n"
        "property float x\nproperty float y\nproperty float z\nproperty float intensity\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with open(path, "wb") as out:
        out.write(header.encode())
        if encoding == "ascii":
            for row in np.column_stack([xyz, intensity]):
                out.write((" ".join(f"{float(v):.9g}" for v in row) + "\n").encode())
            out.write(b"3 0 1 2\n")
        else:
            order = "<" if encoding == "binary_little_endian" else ">"
            out.write(np.column_stack([xyz, intensity]).astype(order + "f4").tobytes())
            out.write(np.array([3], "u1").tobytes() + np.array([0, 1, 2], order + "i4").tobytes())


WRITERS = {
    "bin": lambda p, xyz, i: write_bin(p.with_suffix(".bin"), xyz, i),
    "pcd_ascii": lambda p, xyz, i: write_pcd(p.with_suffix(".pcd"), xyz, i, binary=False),
    "pcd_binary": lambda p, xyz, i: write_pcd(p.with_suffix(".pcd"), xyz, i, binary=True),
    "pcd_binary_extra_fields": lambda p, xyz, i: write_pcd(
        p.with_suffix(".pcd"), xyz, i, binary=True, extra_ring=True
    ),
    "ply_ascii": lambda p, xyz, i: write_ply(p.with_suffix(".ply"), xyz, i, "ascii"),
    "ply_binary_le": lambda p, xyz, i: write_ply(
        p.with_suffix(".ply"), xyz, i, "binary_little_endian"
    ),
    "ply_binary_be": lambda p, xyz, i: write_ply(
        p.with_suffix(".ply"), xyz, i, "binary_big_endian"
    ),
}
SUFFIX = {name: "." + name.split("_")[0] for name in WRITERS}


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_every_format_gives_back_the_points_it_holds(tmp_path, kind):
    xyz, intensity = _points()
    WRITERS[kind](tmp_path / "scan", xyz, intensity)
    points, read_intensity = read_scan((tmp_path / "scan").with_suffix(SUFFIX[kind]))
    assert points.dtype == np.float32 and points.shape == (500, 3)
    np.testing.assert_array_equal(points, xyz)
    np.testing.assert_array_equal(read_intensity, intensity)


def test_a_pcd_written_by_hand_and_one_without_intensity(tmp_path):
    path = tmp_path / "hand.pcd"
    path.write_text(
        "# .PCD v.7 - Point Cloud Data file format\nVERSION .7\nFIELDS x y z\nSIZE 4 4 4\n"
        "TYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\n"
        "DATA ascii\n0.93773 0.33763 0\n-1.5 2.25 3.125\n"
    )
    points, intensity = read_scan(path)
    assert intensity is None
    np.testing.assert_array_equal(
        points, np.array([[0.93773, 0.33763, 0], [-1.5, 2.25, 3.125]], "f4")
    )


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("short.bin", b"\0" * 20, r"short\.bin: 20 bytes, not a multiple of 16"),
        ("noxyz.pcd", b"FIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 0\nDATA ascii\n", "no field 'z'"),
        (
            "cut.pcd",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\nPOINTS 3\nDATA binary\n" + b"\0" * 20,
            r"cut\.pcd: PCD binary data has 20 bytes, 3 points of 12 bytes need 36",
        ),
        (
            "zip.pcd",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA binary_compressed\n",
            "'binary_compressed' is not supported",
        ),
        ("text.pcd", b"hello\n", r"text\.pcd: not a PCD file"),
        ("mesh.ply", b"ply\nformat ascii 1.0\nelement face 0\nend_header\n", "no 'vertex'"),
        (
            "lines.ply",
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n1 2 3\n",
            r"lines\.ply: PLY ascii data has 1 vertex lines, expected 2",
        ),
    ],
)
def test_a_corrupt_scan_is_named_with_its_problem(tmp_path, name, content, message):
    (tmp_path / name).write_bytes(content)
    with pytest.raises(SourceError, match=message):
        read_scan(tmp_path / name)


# --------------------------------------------------------------------------------------
# Folders: times, poses, frames


def _cfg(root, *overrides):
    return validate_config(
        compose_conf(
            [
                "data=scan_folder",
                f"data.root={root}",
                f"data.scan_folder.sensor_xyz_m=[{MOUNT[0]},{MOUNT[1]},{MOUNT[2]}]",
                *overrides,
            ]
        )
    )


def _poses(count: int) -> np.ndarray:
    """World-from-sensor poses: a drive along a gentle left curve."""
    poses = np.tile(np.eye(4), (count, 1, 1))
    for k in range(count):
        yaw = 0.02 * k
        poses[k, :2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        poses[k, :3, 3] = [1.2 * k, 0.01 * k * k, 0.0]
    return poses


def _write_poses(path, poses):
    np.savetxt(path, poses[:, :3, :].reshape(len(poses), 12), fmt="%.12g")


def test_a_folder_with_times_and_poses_files_gives_frame_records(tmp_path):
    scans = [_points(300, seed=k) for k in range(3)]
    for k, (xyz, intensity) in enumerate(scans):
        write_bin(tmp_path / f"{k:06d}.bin", xyz, intensity)
    (tmp_path / "times.txt").write_text("0.0\n0.1\n0.2\n")
    poses = _poses(3)
    _write_poses(tmp_path / "poses.txt", poses)
    (segment,) = open_segments(_cfg(tmp_path).data)
    assert segment.name == tmp_path.name and segment.num_frames == 3
    assert not has_dynamic_labels(segment)
    mount = np.eye(4)
    mount[:3, 3] = MOUNT
    for k, frame in enumerate(segment):
        frame.validate(where=f"frame {k}: ")
        assert frame.timestamp_us == 100_000 * k
        assert len(frame.boxes) == 0 and frame.moving is None and frame.ground is None
        np.testing.assert_allclose(frame.points, scans[k][0] + np.float32(MOUNT), atol=1e-5)
        np.testing.assert_array_equal(frame.intensity, scans[k][1])
        np.testing.assert_allclose(frame.sensor_origin, MOUNT)
        np.testing.assert_allclose(frame.pose, mount @ poses[k] @ np.linalg.inv(mount), atol=1e-9)
        # A point seen by the sensor lands where the sensor pose puts it.
        world_by_sensor = poses[k][:3, :3] @ scans[k][0][0] + poses[k][:3, 3]
        world_by_frame = frame.pose[:3, :3] @ frame.points[0] + frame.pose[:3, 3]
        np.testing.assert_allclose(world_by_frame, world_by_sensor + MOUNT, atol=1e-4)


def test_times_from_file_names_in_seconds_or_nanoseconds(tmp_path):
    xyz, intensity = _points(10)
    seconds = tmp_path / "seconds"
    seconds.mkdir()
    for stem in ("1552440195.362591", "1552440195.462591", "1552440195.5626"):
        write_pcd(seconds / f"{stem}.pcd", xyz, intensity, binary=True)
    ordered, times = scan_times(seconds, list(seconds.iterdir()), "times.txt", None)
    assert [p.stem for p in ordered][0] == "1552440195.362591"
    assert times.tolist() == [1552440195362591, 1552440195462591, 1552440195562600]
    nanos = tmp_path / "nanos"
    nanos.mkdir()
    # Numeric order, not text order: 9... sorts after 10... as text.
    for stem in ("999999999999999999", "1000000000100000000"):
        write_ply(nanos / f"{stem}.ply", xyz, intensity, "binary_little_endian")
    ordered, times = scan_times(nanos, list(nanos.iterdir()), "times.txt", None)
    assert times.tolist() == [1_000_000_000_000_000, 1_000_000_000_100_000]
    frames = tmp_path / "frames"
    frames.mkdir()
    for k in range(3):
        write_bin(frames / f"{k:06d}.bin", xyz, intensity)
    with pytest.raises(SourceError, match=r"000000\.bin is unknown.*times file.*rate_hz"):
        scan_times(frames, list(frames.iterdir()), "times.txt", None)
    _, times = scan_times(frames, list(frames.iterdir()), "times.txt", 10.0)
    assert times.tolist() == [0, 100_000, 200_000]


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("times_count", r"times\.txt: 2 times for 3 scans"),
        ("times_text", r"times\.txt: line 2 is not one time in seconds"),
        ("times_order", r"scan times do not increase at 000001\.bin -> 000002\.bin"),
        ("poses_count", r"poses\.txt: 2 poses for 3 scans"),
        ("poses_values", r"poses\.txt: line 1 \(poses\) has 11 values, expected 12"),
        ("nan_points", r"000001\.bin: 1 of 300 points have non-finite coordinates"),
        ("corrupt_scan", r"000002\.bin: 7 bytes, not a multiple of 16"),
    ],
)
def test_bad_input_names_the_file_and_spares_the_other_folders(tmp_path, damage, message):
    for name in ("bad", "good"):
        folder = tmp_path / name
        folder.mkdir()
        for k in range(3):
            write_bin(folder / f"{k:06d}.bin", *_points(300, seed=k))
        (folder / "times.txt").write_text("0.0\n0.1\n0.2\n")
        _write_poses(folder / "poses.txt", _poses(3))
    bad = tmp_path / "bad"
    if damage == "times_count":
        (bad / "times.txt").write_text("0.0\n0.1\n")
    elif damage == "times_text":
        (bad / "times.txt").write_text("0.0\nnoon\n0.2\n")
    elif damage == "times_order":
        (bad / "times.txt").write_text("0.0\n0.2\n0.1\n")
    elif damage == "poses_count":
        _write_poses(bad / "poses.txt", _poses(2))
    elif damage == "poses_values":
        (bad / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n" * 3)
    elif damage == "nan_points":
        xyz, intensity = _points(300, seed=1)
        xyz[7, 1] = np.nan
        write_bin(bad / "000001.bin", xyz, intensity)
    elif damage == "corrupt_scan":
        (bad / "000002.bin").write_bytes(b"\0" * 7)
    broken, good = open_segments(_cfg(tmp_path).data)
    assert broken.name == "bad" and good.name == "good"
    with pytest.raises(SourceError, match=message):
        list(broken)
    assert len(list(good)) == 3


def test_non_finite_points_can_be_dropped(tmp_path):
    xyz, intensity = _points(300)
    xyz[[3, 9], 0] = np.nan
    write_pcd(tmp_path / "1.5.pcd", xyz, intensity, binary=False)
    cfg = _cfg(tmp_path, "data.scan_folder.drop_non_finite=true", "data.scan_folder.odometry=none")
    _write_poses(tmp_path / "poses.txt", _poses(1))
    (frame,) = list(open_segments(cfg.data)[0])
    assert frame.num_points == 298 and frame.timestamp_us == 1_500_000
    np.testing.assert_array_equal(frame.intensity, np.delete(intensity, [3, 9]))


def test_segment_selection_missing_poses_and_bad_options(tmp_path):
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        write_bin(tmp_path / name / "0.5.bin", *_points(50))
    cfg = _cfg(tmp_path, "data.scan_folder.segments=[b]", "data.scan_folder.odometry=none")
    (segment,) = open_segments(cfg.data)
    assert segment.name == "b"
    with pytest.raises(SourceError, match=r"b/poses\.txt: poses file is missing"):
        list(segment)
    with pytest.raises(SourceError, match=r"segment 'c' \(data\.scan_folder\.segments\) not found"):
        open_segments(_cfg(tmp_path, "data.scan_folder.segments=[c]").data)
    with pytest.raises(SourceError, match=r"nowhere: scan folder does not exist"):
        open_segments(_cfg(tmp_path / "nowhere").data)
    write_pcd(tmp_path / "a" / "0.6.pcd", *_points(50), binary=True)
    broken = open_segments(_cfg(tmp_path, "data.scan_folder.segments=[a]").data)[0]
    with pytest.raises(SourceError, match=r"scans of several formats \(\.bin, \.pcd\)"):
        list(broken)
    with pytest.raises(ConfigError, match=r"data\.scan_folder\.odometry"):
        _cfg(tmp_path, "data.scan_folder.odometry=gps")
    with pytest.raises(ConfigError, match=r"data\.scan_folder\.kiss_icp\.ground"):
        _cfg(tmp_path, "data.scan_folder.kiss_icp.ground=flatten")


def test_preprocess_on_a_scan_folder_uses_predicted_masks(workdir):
    from dataset_writers import simulated

    frames, _ = simulated(4)
    mount = np.eye(4)
    mount[:3, 3] = frames[0].sensor_origin
    drive = workdir / "scans" / "drive"
    drive.mkdir(parents=True)
    for k, frame in enumerate(frames):
        write_pcd(
            drive / f"{k:06d}.pcd",
            frame.points - frame.sensor_origin,
            np.ones(frame.num_points),
            True,
        )
    (drive / "times.txt").write_text("".join(f"{f.timestamp_us / 1e6:.6f}\n" for f in frames))
    _write_poses(drive / "poses.txt", np.stack([f.pose @ mount for f in frames]))
    x, y, z = frames[0].sensor_origin
    cfg = compose_conf(
        [
            "data=scan_folder",
            f"data.root={workdir / 'scans'}",
            f"data.scan_folder.sensor_xyz_m=[{x},{y},{z}]",
            "preprocess.num_workers=1",
            "preprocess.figure_frame=1",
            "tracking.enabled=false",
        ]
    )
    (segment,) = open_segments(validate_config(cfg).data)
    for original, frame in zip(frames, segment):
        np.testing.assert_allclose(frame.points, original.points, atol=1e-5)
        # The world moves by the mounting (pose M T inv(M)): a fixed frame, as any.
        np.testing.assert_allclose(frame.pose, mount @ original.pose, atol=1e-9)
    metrics = preprocess.run(cfg)
    manifest = store.read_manifest(workdir / "data/grids/manifest.json")
    assert manifest["source"] == "scan_folder" and metrics["frames"] == 4
    assert [(s["name"], s["dynamic_labels"]) for s in manifest["segments"]] == [("drive", False)]
    assert not store.store_has_motion_labels(manifest)


# --------------------------------------------------------------------------------------
# Poses by LiDAR odometry on simulated scans

SIM_SCANS = [
    "data.sim.lidar.num_beams=32",
    "data.sim.lidar.azimuth_steps=512",
    "data.sim.frames_per_segment=20",
]
# Measured on this segment: ATE 0.12 m over 11.8 m of driving (a broken estimator that
# stands still scores several metres).
MAX_ATE_M = 0.3


def test_odometry_recovers_the_trajectory_of_simulated_scans(tmp_path):
    pytest.importorskip("kiss_icp")
    sim = OmegaConf.to_object(validate_config(compose_conf(SIM_SCANS)).data.sim)
    frames = list(simulate_segment(sim, seed=0, index=2))
    mount = tuple(float(v) for v in frames[0].sensor_origin)
    drive = tmp_path / "drive"
    drive.mkdir()
    for k, frame in enumerate(frames):  # sensor-frame scans, no poses file
        write_bin(
            drive / f"{k:06d}.bin", frame.points - frame.sensor_origin, np.ones(frame.num_points)
        )
    (drive / "times.txt").write_text("".join(f"{f.timestamp_us / 1e6:.6f}\n" for f in frames))
    cfg = validate_config(
        compose_conf(
            [
                "data=scan_folder",
                f"data.root={tmp_path}",
                f"data.scan_folder.sensor_xyz_m=[{mount[0]},{mount[1]},{mount[2]}]",
            ]
        )
    )
    (segment,) = open_segments(cfg.data)
    estimated = np.stack([frame.pose for frame in segment])
    true = np.linalg.inv(frames[0].pose) @ np.stack([f.pose for f in frames])
    errors = np.linalg.norm(estimated[:, :3, 3] - true[:, :3, 3], axis=1)
    travelled = np.linalg.norm(np.diff(true[:, :3, 3], axis=0), axis=1).sum()
    ate = float(np.sqrt(np.mean(errors**2)))
    assert travelled > 5.0, "the segment must drive for the check to mean something"
    assert ate < MAX_ATE_M, f"ATE {ate:.3f} m over {travelled:.1f} m"
    assert errors[-1] < 0.03 * travelled
    yaw_error = np.arctan2(
        (np.linalg.inv(true[-1]) @ estimated[-1])[1, 0],
        (np.linalg.inv(true[-1]) @ estimated[-1])[0, 0],
    )
    assert abs(yaw_error) < np.radians(2.0)
    # The second pass reuses the first's poses.
    np.testing.assert_array_equal(np.stack([frame.pose for frame in segment]), estimated)
