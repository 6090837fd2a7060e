"""The streaming forecaster (:mod:`dynocc.runtime`) against the batch pipeline, and every way
a stream misbehaves.

A tiny pipeline (``experiment=tiny`` with 12-frame segments) runs once in a scratch checkout;
streaming its segments sweep by sweep must give the stages' own grids (SGM and RGM
bit-equal, eOGM to float32 rounding, masks equal to ``generate_masks``'s) and ``evaluate``'s
predictions on the same windows.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from scratch import enter_scratch_checkout

from dynocc.config.compose import compose_conf
from dynocc.data.sources import open_segments
from dynocc.errors import ConfigError
from dynocc.grids import Cell
from dynocc.grids.evidential import EvidentialFilter, evidential_ogms
from dynocc.grids.warp import relative_se2, warp_masses
from dynocc.runtime import PERIOD_US, StreamingForecaster
from dynocc.store import grids as store
from dynocc.store.grids import masses_to_float16
from dynocc.store.masks import read_segment_masks

CONFIG = [
    "experiment=tiny",
    "data.sim.frames_per_segment=12",
    "segmenter.rgm_offsets=[2]",  # the second stored offset: channel selection is tested
]
PREDICTORS = {  # name -> (family, mask source, ego motion)
    "double_prong_predicted": ("double_prong", "predicted", "implicit"),
    "prednet_ego": ("prednet", "none", "compensated"),
}
# a predictor of 3 observed frames, for the forecaster's shorter observed window
OBSERVED3_WINDOW = ["predictor.observed=3", "predictor.window=5"]
OBSERVED3_PREDICTOR = "double_prong_predicted_ego_observed3"


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """simulate, preprocess, train_segmenter, generate_masks and two predictors, run in a
    scratch checkout; yields its root (the working directory of this module's tests)."""
    from dynocc.stages import (
        generate_masks,
        preprocess,
        simulate,
        train_predictor,
        train_segmenter,
    )

    with pytest.MonkeyPatch.context() as patch:
        root = enter_scratch_checkout(tmp_path_factory.mktemp("runtime"), patch)
        cfg = compose_conf(CONFIG)
        simulate.run(cfg)
        preprocess.run(cfg)
        train_segmenter.run(cfg)
        generate_masks.run(cfg)
        for name, (model, mask, ego_motion) in PREDICTORS.items():
            train_predictor.run(
                compose_conf(
                    [
                        *CONFIG,
                        f"predictor.family={model}",
                        f"predictor.mask_source={mask}",
                        f"predictor.name={name}",
                        f"predictor.ego_motion={ego_motion}",
                    ]
                )
            )
        train_predictor.run(
            compose_conf(
                [
                    *CONFIG,
                    *OBSERVED3_WINDOW,
                    "predictor.family=double_prong",
                    "predictor.mask_source=predicted",
                    f"predictor.name={OBSERVED3_PREDICTOR}",
                    "predictor.ego_motion=compensated",
                ]
            )
        )
        yield root


@pytest.fixture(scope="module")
def cfg(pipeline):
    return compose_conf(CONFIG)


@pytest.fixture(scope="module")
def segments(cfg):
    return open_segments(cfg.data)


def stream(forecaster: StreamingForecaster, segment) -> list:
    return [
        forecaster.update(f.points, f.pose, f.timestamp_us, sensor_origin=f.sensor_origin)
        for f in segment
    ]


def streamed_windows(forecaster: StreamingForecaster, dataset, segments, offset: int):
    """``(item, record)`` for every window of ``dataset``: ``record`` is the forecaster's at
    sweep ``start + offset`` of the window's segment. Each segment streams once, from a
    reset, and its records are read after the whole segment has streamed: a compensated
    model's own frames, made on first access, must still be those of their sweep."""
    by_name = {s.name: s for s in segments}
    streamed: dict[str, list] = {}
    for index in range(len(dataset)):
        item = dataset[index]
        if item["segment"] not in streamed:
            forecaster.reset()
            streamed[item["segment"]] = stream(forecaster, by_name[item["segment"]])
        yield item, streamed[item["segment"]][item["start"] + offset]


# ----------------------------------------------------------------------------- equivalence


def test_streamed_grids_equal_the_stages(cfg, segments):
    forecaster = StreamingForecaster.from_run("models", predictor="double_prong_predicted")
    store_dir = Path(cfg.preprocess.out_dir)
    manifest = store.read_manifest(store_dir / "manifest.json")
    assert len(segments) == len(manifest["segments"]) == 3
    for segment, entry in zip(segments, manifest["segments"]):
        forecaster.reset()
        records = stream(forecaster, segment)
        grids = store.read_segment_grids(store_dir / entry["file"])
        assert len(records) == grids.sgm.shape[0] == 12
        assert all(r.flags.accepted and not r.flags.warnings for r in records)
        np.testing.assert_array_equal(np.stack([r.sgm for r in records]), grids.sgm)
        np.testing.assert_array_equal(np.stack([r.rgm for r in records]), grids.rgm)
        np.testing.assert_array_equal(
            np.stack([r.flags.rgm_valid for r in records]), grids.rgm_valid
        )
        eogm = np.stack([r.eogm for r in records])
        reference = evidential_ogms(
            grids.sgm, grids.poses, forecaster.spec, alpha=cfg.preprocess.alpha
        )
        np.testing.assert_allclose(eogm, reference, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(masses_to_float16(eogm, axis=1), grids.eogm)
        masks = read_segment_masks(cfg.masks.out_dir, entry["name"], grids.sgm.shape)
        np.testing.assert_array_equal(np.stack([r.dynamic_mask for r in records]), masks)
        occupied = grids.sgm == Cell.OCCUPIED
        probability = np.stack([r.dynamic_probability for r in records])
        assert np.all(probability[~occupied] == 0)


@pytest.mark.parametrize("name", list(PREDICTORS))
def test_streamed_forecasts_equal_evaluate(cfg, segments, name):
    from dynocc.stages.evaluate import _datamodule, _load_model

    forecaster = StreamingForecaster.from_run("models", predictor=name)
    module, mask_source = _load_model(cfg, name)
    dataset = _datamodule(cfg, mask_source).dataset("test")
    assert len(dataset) >= 2
    observed = cfg.predictor.observed
    for item, record in streamed_windows(forecaster, dataset, segments, observed - 1):
        batch = {k: (v[None] if torch.is_tensor(v) else [v]) for k, v in item.items()}
        with torch.inference_mode():
            expected = module.predict_future(batch)[0].numpy()
        assert record.future_pose_source == "constant_velocity"
        assert record.future_own_frames.shape == expected.shape
        np.testing.assert_allclose(record.future_own_frames, expected, rtol=0, atol=1e-5)
        assert record.future_poses.shape == (cfg.predictor.window - observed, 4, 4)
        # `future` is `own` in the current vehicle frame (the numpy warp, independently)
        spec, size = forecaster.spec, forecaster.spec.size
        inside = np.zeros((size, size), bool)
        inside[8:-8, 8:-8] = True  # away from the border, where cells enter vacuous
        for j, pose in enumerate(record.future_poses):
            if forecaster.predictor.compensated:  # current (fixed) frame -> frame j
                # the ego's after the warp; vacuous before it unless the model learned it
                footprint = forecaster._ego_mask
                vacate = footprint & (not forecaster.predictor.learned_footprint)
                source = np.where(vacate, 0.0, record.future[j])
                outside = forecaster.predictor.hparams.outside_fill  # the fill too, everywhere
                moved = warp_masses(source, relative_se2(record.pose, pose), spec, outside=outside)
                keep = ~footprint
                np.testing.assert_allclose(
                    moved[:, keep], record.future_own_frames[j][:, keep], atol=1e-5
                )
            else:  # frame j -> current frame
                moved = warp_masses(
                    record.future_own_frames[j], relative_se2(pose, record.pose), spec
                )
                np.testing.assert_allclose(moved[:, inside], record.future[j][:, inside], atol=1e-5)


def test_a_planned_trajectory_replaces_the_extrapolation(cfg, segments):
    """Planned poses equal to the recorded ones give evaluate's ``_planned`` row."""
    from dynocc.stages.evaluate import _datamodule, _load_model

    forecaster = StreamingForecaster.from_run("models", predictor="prednet_ego")
    module, _ = _load_model(cfg, "prednet_ego")
    module.future_pose_source = "recorded"
    item = _datamodule(cfg, "none").dataset("test")[0]
    frames = list(next(s for s in segments if s.name == item["segment"]))
    observed, start = cfg.predictor.observed, item["start"]
    record = None
    for t, frame in enumerate(frames[: start + observed]):
        planned = np.stack([f.pose for f in frames[t + 1 : t + 1 + forecaster.horizon]])
        if len(planned) < forecaster.horizon:
            planned = None
        record = forecaster.update(
            frame.points, frame.pose, frame.timestamp_us, frame.sensor_origin, planned
        )
    batch = {k: (v[None] if torch.is_tensor(v) else [v]) for k, v in item.items()}
    with torch.inference_mode():
        expected = module.predict_future(batch)[0].numpy()
    assert record.future_pose_source == "recorded"
    np.testing.assert_allclose(record.future_own_frames, expected, rtol=0, atol=1e-5)
    np.testing.assert_allclose(record.future_poses, item["poses"][observed:].numpy())


def test_a_shorter_observed_window_forecasts_as_evaluate_on_its_last_frames(segments):
    """``observed_frames=2`` on a predictor trained on 3: the forecast from the last 2
    sweeps is ``evaluate``'s model run on the last 2 frames of each window."""
    from dynocc.stages.evaluate import _datamodule, _load_model

    cfg = compose_conf([*CONFIG, *OBSERVED3_WINDOW])
    full = StreamingForecaster.from_run("models", predictor=OBSERVED3_PREDICTOR)
    short = StreamingForecaster(full.params, full.segmenter, full.predictor, observed_frames=2)
    assert (full.observed, short.observed, short.horizon) == (3, 2, full.horizon)
    assert full.predictor.hparams.observed == 3  # the module passed in is left as it is
    records = stream(short, segments[0])
    assert records[0].future is None and all(r.future is not None for r in records[1:])
    module, mask_source = _load_model(cfg, OBSERVED3_PREDICTOR)
    module.hparams.observed = 2
    dataset = _datamodule(cfg, mask_source).dataset("test")
    assert len(dataset) >= 2
    pairs = zip(
        streamed_windows(short, dataset, segments, 2),  # the window's last observed sweep
        streamed_windows(full, dataset, segments, 2),
    )
    for (item, record), (_, whole_window) in pairs:
        window = {  # frames 1 .. 4: the last 2 observed (frame 2, the reference, among them)
            key: (value[None, 1:] if value.ndim else value[None])
            if torch.is_tensor(value)
            else [value]
            for key, value in item.items()
        }
        with torch.inference_mode():
            expected = module.predict_future(window)[0].numpy()
        np.testing.assert_allclose(record.future_own_frames, expected, rtol=0, atol=1e-5)
        # and not what the 3-frame window gives: its first frame counted
        assert np.abs(expected - whole_window.future_own_frames).max() > 1e-6


@pytest.mark.parametrize("observed_frames", [1, 4, True, np.True_, 2.5, "2"])
def test_a_bad_observed_window_is_refused(pipeline, observed_frames):
    with pytest.raises(ConfigError, match="observed_frames must be an integer from 2"):
        StreamingForecaster.from_run(
            "models", predictor=OBSERVED3_PREDICTOR, observed_frames=observed_frames
        )
    with pytest.raises(ConfigError, match="there is no predictor"):
        StreamingForecaster.from_run("models", predictor=None, observed_frames=2)


def test_numpy_integers_set_the_observed_window(pipeline):
    for observed_frames, observed in ((np.int64(2), 2), (3, 3), (None, 3)):
        forecaster = StreamingForecaster.from_run(
            "models", predictor=OBSERVED3_PREDICTOR, observed_frames=observed_frames
        )
        assert forecaster.observed == observed and forecaster.horizon == 2
        assert forecaster.predictor.hparams.observed == observed
        # the module it runs gives the same forecaster again (another backend, say)
        again = StreamingForecaster(forecaster.params, forecaster.segmenter, forecaster.predictor)
        assert (again.observed, again.horizon) == (observed, 2)


def test_a_still_ego_predicts_the_same_in_current_and_own_frames(pipeline):
    """With the ego standing still every future vehicle frame is the current one."""
    forecaster = StreamingForecaster.from_run("models", predictor="double_prong_predicted")
    points = _block_points()
    for t in range(forecaster.observed):
        record = forecaster.update(points, np.eye(4), t * PERIOD_US)
    np.testing.assert_allclose(record.future_poses, np.broadcast_to(np.eye(4), (2, 4, 4)))
    np.testing.assert_allclose(record.future, record.future_own_frames, atol=1e-6)


# ----------------------------------------------------------------------------- a stream misbehaves


def _block_points(x: float = 8.0, y: float = 3.0) -> np.ndarray:
    """A wall of returns 1 m wide around ``(x, y)`` and ground returns around the ego."""
    rng = np.random.default_rng(0)
    wall = np.column_stack(
        [
            x + rng.uniform(-0.5, 0.5, 200),
            y + rng.uniform(-0.5, 0.5, 200),
            rng.uniform(0.3, 2.0, 200),
        ]
    )
    ground = np.column_stack(
        [rng.uniform(-15, 15, 800), rng.uniform(-15, 15, 800), rng.normal(0.0, 0.02, 800)]
    )
    return np.concatenate([wall, ground]).astype(np.float32)


def _pose(x_m: float, yaw_rad: float = 0.0) -> np.ndarray:
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(yaw_rad), -np.sin(yaw_rad)], [np.sin(yaw_rad), np.cos(yaw_rad)]]
    pose[0, 3] = x_m
    return pose


def _sweeps(count: int, speed_mps: float = 5.0):
    """(points, pose, timestamp) of a drive at ``speed_mps`` past a wall, 10 Hz."""
    return [
        (_block_points(x=20.0 - speed_mps * 0.1 * t), _pose(speed_mps * 0.1 * t), t * PERIOD_US)
        for t in range(count)
    ]


@pytest.fixture(scope="module")
def forecaster_factory(pipeline):
    return lambda: StreamingForecaster.from_run("models", predictor="double_prong_predicted")


def _clean_stream(factory, sweeps) -> list:
    """The records of ``sweeps`` through a fresh forecaster, nothing else in between."""
    reference = factory()
    return [reference.update(*sweep) for sweep in sweeps]


def _same(a, b) -> None:
    for key in ("sgm", "rgm", "eogm", "dynamic_mask", "future"):
        x, y = getattr(a, key), getattr(b, key)
        assert (x is None) == (y is None), key
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=key)


def test_start_up_returns_what_it_can_with_flags(forecaster_factory):
    forecaster = forecaster_factory()
    records = [forecaster.update(*sweep) for sweep in _sweeps(6)]
    offsets = forecaster.rgm_offsets  # [1, 2, 5]
    for t, record in enumerate(records):
        assert record.flags.accepted
        assert record.sgm is not None and record.eogm is not None
        assert list(record.flags.rgm_valid) == [t >= k for k in offsets]
        assert not record.rgm[~record.flags.rgm_valid].any()  # missing RGMs are all zero
        assert record.flags.window_frames == min(t + 1, forecaster.observed)
        assert (record.future is None) == (t + 1 < forecaster.observed)
    assert records[-1].future.shape == (forecaster.horizon, 2, 128, 128)
    assert set(records[-1].timings_ms) == {
        "ground",
        "sgm",
        "rgm",
        "eogm",
        "segmenter",
        "predictor",
        "total",
    }


def test_bad_sweeps_are_rejected_and_leave_no_trace(forecaster_factory):
    """Each bad sweep between good ones is rejected with its reason; the good sweeps then
    give exactly what a clean stream gives."""
    sweeps = _sweeps(8)
    clean = _clean_stream(forecaster_factory, sweeps)
    points, pose, _ = sweeps[2]
    bad_inputs = {
        "timestamp 100000 us does not follow": (points, pose, sweeps[1][2]),
        "timestamp 0 us does not follow": (points, pose, 0),
        "points have shape (1000, 2)": (points[:, :2], pose, sweeps[2][2]),
        "points have dtype <U3": (np.full((5, 3), "abc"), pose, sweeps[2][2]),
        "pose has non-finite entries": (points, np.full((4, 4), np.nan), sweeps[2][2]),
        "pose has shape (3, 3)": (points, np.eye(3), sweeps[2][2]),
        "not a rigid transform": (points, 2 * np.eye(4), sweeps[2][2]),
        "not an integer": (points, pose, "soon"),
        "timestamp 100000.5 is not an integer": (points, pose, 100000.5),
        "timestamp True is not": (points, pose, True),
        "timestamp '200000' is not": (points, pose, "200000"),
        "outside int64": (points, pose, 10**30),
        "ms after the previous one": (points, pose, sweeps[1][2] + 30_000),  # 33 Hz
        "sensor_origin [100.0, 0.0, 1.8] m is not inside the grid": (points, pose, sweeps[2][2]),
    }
    forecaster = forecaster_factory()
    got = []
    for t, sweep in enumerate(sweeps):
        if t == 2:
            for reason, bad in bad_inputs.items():
                origin = [100.0, 0.0, 1.8] if reason.startswith("sensor_origin") else None
                record = forecaster.update(*bad, sensor_origin=origin)
                assert not record.flags.accepted and reason in record.flags.reason, (
                    reason,
                    record.flags.reason,
                )
                assert record.sgm is None and record.future is None
        got.append(forecaster.update(*sweep))
    for a, b in zip(got, clean):
        _same(a, b)


def test_a_failure_inside_a_step_rejects_the_sweep_and_restores_the_state(forecaster_factory):
    sweeps = _sweeps(8)
    clean = _clean_stream(forecaster_factory, sweeps)
    forecaster = forecaster_factory()
    got = [forecaster.update(*s) for s in sweeps[:3]]
    segment = forecaster._segment
    forecaster._segment = lambda *a: (_ for _ in ()).throw(RuntimeError("out of memory"))
    record = forecaster.update(*sweeps[3])  # fails after the SGM, RGM and eOGM steps ran
    assert not record.flags.accepted
    assert "processing failed (RuntimeError: out of memory)" in record.flags.reason
    forecaster._segment = segment
    got += [forecaster.update(*s) for s in sweeps[3:]]
    for a, b in zip(got, clean):
        _same(a, b)


def test_integral_timestamps_of_any_type_are_accepted(forecaster_factory):
    sweeps = _sweeps(3)
    clean = _clean_stream(forecaster_factory, sweeps)
    forecaster = forecaster_factory()
    for (points, pose, stamp), cast, expected in zip(sweeps, (np.int64, float, np.float32), clean):
        record = forecaster.update(points, pose, cast(stamp))
        assert record.flags.accepted and record.timestamp_us == stamp
        _same(record, expected)


def test_bad_planned_poses_are_ignored_with_a_warning(forecaster_factory):
    forecaster = StreamingForecaster.from_run("models", predictor="prednet_ego")
    sweeps = _sweeps(3)
    forecaster.update(*sweeps[0])
    record = forecaster.update(*sweeps[1], planned_poses=np.eye(4)[None])  # 1 pose, not 2
    assert record.flags.accepted and record.future_pose_source == "constant_velocity"
    assert any("planned_poses ignored" in w for w in record.flags.warnings)
    planned = np.stack([_pose(0.5 * (2 + n)) for n in range(forecaster.horizon)])
    record = forecaster.update(*sweeps[2], planned_poses=planned)
    assert record.future_pose_source == "recorded"
    np.testing.assert_allclose(record.future_poses, planned)


def test_bad_points_are_cleaned(forecaster_factory):
    sweeps = _sweeps(2)
    clean = _clean_stream(forecaster_factory, sweeps)
    points, pose, stamp = sweeps[1]
    variants = {
        "non-finite rows": np.concatenate(
            [points, [[np.nan, 0, 0], [np.inf, 1, 1], [0, -np.inf, 2]]]
        ).astype(np.float32),
        "float64": points.astype(np.float64),
        "intensity column": np.column_stack([points, np.ones(len(points))]),
    }
    for name, variant in variants.items():
        forecaster = forecaster_factory()
        forecaster.update(*sweeps[0])
        record = forecaster.update(variant, pose, stamp)
        assert record.flags.accepted, name
        assert record.flags.dropped_points == (3 if name == "non-finite rows" else 0)
        _same(record, clean[1])


def test_an_empty_sweep_is_a_sweep(forecaster_factory):
    forecaster = forecaster_factory()
    forecaster.update(*_sweeps(1)[0])
    record = forecaster.update(np.zeros((0, 3), np.float32), _pose(0.5), PERIOD_US)
    assert record.flags.accepted
    assert not (record.sgm == Cell.OCCUPIED).any()
    assert np.isfinite(record.eogm).all()
    assert not record.dynamic_mask.any()
    record = forecaster.update(*_sweeps(3)[2])  # and the stream goes on
    assert record.flags.accepted and record.future is not None


def test_extreme_coordinates_are_far_returns(forecaster_factory):
    """Finite but absurd coordinates (float32's range) are returns far outside the grid: no
    cell of theirs, no crash, finite grids, and the stream goes on."""
    forecaster = forecaster_factory()
    points, pose, stamp = _sweeps(1)[0]
    absurd = np.array([[1e30, 1e30, 1.0], [-3e38, 2e38, 5e37], [1e9, 0.0, 0.0]], np.float32)
    record = forecaster.update(np.concatenate([points, absurd]), pose, stamp)
    assert record.flags.accepted and np.isfinite(record.eogm).all()
    clean = forecaster_factory().update(points, pose, stamp)
    assert (record.sgm == Cell.OCCUPIED).sum() == (clean.sgm == Cell.OCCUPIED).sum()
    assert forecaster.update(*_sweeps(2)[1]).future is not None


def test_a_dropped_sweep_restarts_the_history_and_ages_the_eogm(forecaster_factory):
    sweeps = _sweeps(12)
    forecaster = forecaster_factory()
    for sweep in sweeps[:6]:
        before = forecaster.update(*sweep)
    record = forecaster.update(*sweeps[7])  # sweep 6 never came
    assert record.flags.accepted and record.flags.gap_frames == 1 and not record.flags.reset
    assert not record.flags.rgm_valid.any()
    assert record.flags.window_frames == 1 and record.future is None
    assert record.flags.warnings
    # the eOGM is kept and aged once for the missing sweep: a filter fed the same sweeps
    # (the forecaster's own SGMs) and aged by one frame gives it; a reset one does not
    reference = EvidentialFilter(forecaster.spec, alpha=forecaster.params.alpha)
    replay = forecaster_factory()
    for sweep in sweeps[:6]:
        reference.update(replay.update(*sweep).sgm, sweep[1])
    reference.age(1)
    np.testing.assert_array_equal(record.eogm, reference.update(record.sgm, sweeps[7][1]))
    fresh = EvidentialFilter(forecaster.spec, alpha=forecaster.params.alpha)
    assert np.abs(record.eogm - fresh.update(record.sgm, sweeps[7][1])).max() > 0.1
    assert before.eogm is not None
    # one more sweep completes the (observed = 2) window again; outputs are finite
    record = forecaster.update(*sweeps[8])
    assert record.future is not None and np.isfinite(record.future).all()
    assert list(record.flags.rgm_valid) == [True, False, False]


def test_a_long_gap_and_a_pose_jump_reset(forecaster_factory):
    sweeps = _sweeps(4)
    fresh = forecaster_factory().update(*sweeps[3])
    for case in ("gap", "jump", "spin", "new clock"):
        forecaster = forecaster_factory()
        for sweep in sweeps[:2]:
            forecaster.update(*sweep)
        points, pose, stamp = sweeps[3]
        if case == "gap":  # 3 s later
            record = forecaster.update(points, pose, stamp + 3_000_000)
        elif case == "jump":  # 40 m away 0.2 s later: a relocalisation, not a drive
            jumped = pose.copy()
            jumped[1, 3] += 40.0
            record = forecaster.update(points, jumped, stamp)
        elif case == "spin":  # a half turn in 0.2 s
            record = forecaster.update(points, pose @ _pose(0.0, np.pi), stamp)
            fresh_spin = forecaster_factory().update(points, pose @ _pose(0.0, np.pi), stamp)
        else:  # the clock starts again 5 s back (a new recording)
            record = forecaster.update(points, pose, stamp - 5_000_000)
        assert record.flags.accepted and record.flags.reset, case
        assert any("reset" in w for w in record.flags.warnings)
        assert not record.flags.rgm_valid.any() and record.future is None
        first = fresh_spin if case == "spin" else fresh
        for key in ("sgm", "eogm"):  # the sweep is a first sweep
            np.testing.assert_array_equal(getattr(record, key), getattr(first, key))


def test_checkpoints_without_a_representation_are_refused(pipeline, tmp_path):
    from dynocc.lit.checkpoints import CheckpointError, read_checkpoint

    state = read_checkpoint("models/segmenter/best.ckpt")
    state["hyper_parameters"]["representation"] = None
    torch.save(state, tmp_path / "old.ckpt")
    with pytest.raises(CheckpointError, match="does not record the representation"):
        StreamingForecaster.from_checkpoints(tmp_path / "old.ckpt", None)


def test_a_missing_predictor_names_the_trained_ones(pipeline):
    with pytest.raises(ConfigError, match=r"double_prong_predicted.*prednet_ego"):
        StreamingForecaster.from_run("models", predictor="mim_ego")


# ----------------------------------------------------------------------------- replay and viewer


def test_replay_writes_a_summary_a_gif_and_a_recording_that_reads_back(pipeline, capsys):
    from PIL import Image

    from dynocc.runtime import replay

    rerun = pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")
    from rerun.chunk import RrdReader

    sweeps = 6
    cfg = compose_conf(
        [
            *CONFIG,
            "stream.predictor=double_prong_predicted",
            "stream.segment=1",
            f"stream.max_frames={sweeps}",
            "stream.summary_every=3",
            "stream.gif=outputs/stream/replay.gif",
            "stream.recording=outputs/stream/replay.rrd",
            "stream.summary_path=outputs/stream/latency.json",
        ]
    )
    summary = replay.run(cfg)
    printed = capsys.readouterr().out
    assert "sweep 3/6: total p50" in printed and "sweep 6/6" in printed
    assert summary["sweeps"] == summary["accepted"] == sweeps
    assert summary["forecasts"] == sweeps - (cfg.predictor.observed - 1)
    assert summary["segment"] == open_segments(cfg.data)[1].name
    for step in ("ground", "sgm", "rgm", "eogm", "segmenter", "predictor", "total"):
        assert 0 <= summary[f"{step}_ms_p50"] <= summary[f"{step}_ms_p99"]
    assert summary["total_ms_p50"] >= summary["predictor_ms_p50"]
    saved = json.loads(Path("outputs/stream/latency.json").read_text())
    assert saved == summary
    with Image.open("outputs/stream/replay.gif") as gif:
        assert gif.n_frames == sweeps
        # six 128-cell panels at 2 px a cell, 2-cell gaps, a title and a legend line
        assert gif.size == (2 * (6 * 128 + 5 * 2), 2 * 128 + 18 + 20)
    # the recording: every entity, one row per sweep on the sweep timeline
    assert rerun.__version__
    reader = RrdReader("outputs/stream/replay.rrd")
    assert [r.application_id for r in reader.recordings()] == ["dynocc"]
    rows: dict[str, int] = {}
    for chunk in reader.stream():
        if not chunk.is_static:
            rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    for entity in ("/lidar/points", "/grid/sgm", "/grid/occupancy", "/grid/dynamic_mask"):
        assert rows.get(entity) == sweeps, (entity, rows)
    assert rows["/latency/total"] == sweeps
    # the tiny predictor's horizon is 2 sweeps: its last frame is shown (no +0.5 s)
    assert rows["/forecast/200ms"] == summary["forecasts"]
    assert not any(entity.startswith("/forecast/500") for entity in rows)
    assert not list(Path("outputs/stream").glob(".*tmp*"))


def test_an_interrupted_replay_of_the_real_models_leaves_nothing_behind(pipeline, monkeypatch):
    """Ctrl-C at the fourth sweep of a replay that writes a recording, a GIF and a summary:
    no output and no temp file (the unit cases: ``tests/test_replay_faults.py``)."""
    from dynocc.runtime import replay

    pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")
    update = StreamingForecaster.update
    calls = []

    def interrupted(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return update(self, *args, **kwargs)

    monkeypatch.setattr(StreamingForecaster, "update", interrupted)
    folder = Path("outputs/interrupted")
    cfg = compose_conf(
        [
            *CONFIG,
            "stream.predictor=double_prong_predicted",
            "stream.backend=torch",
            "stream.gif=outputs/interrupted/replay.gif",
            "stream.recording=outputs/interrupted/replay.rrd",
            "stream.summary_path=outputs/interrupted/latency.json",
        ]
    )
    with pytest.raises(KeyboardInterrupt):
        replay.run(cfg)
    assert len(calls) == 4
    assert list(folder.iterdir()) == []


def test_replay_names_a_missing_segment(pipeline):
    from dynocc.errors import ConfigError
    from dynocc.runtime import replay

    with pytest.raises(ConfigError, match="stream.segment='nowhere' is not a segment"):
        replay.run(compose_conf([*CONFIG, "stream.predictor=null", "stream.segment=nowhere"]))


@pytest.mark.parametrize(
    "backend, predictor",
    [
        ("onnxruntime", "double_prong_predicted"),
        ("openvino", "double_prong_predicted"),
        ("openvino", "prednet_ego"),  # compensated, with the learned footprint
        ("openvino", OBSERVED3_PREDICTOR),  # exported for the shorter observed window
    ],
)
def test_an_exported_backend_forecasts_as_torch_does(pipeline, segments, backend, predictor):
    pytest.importorskip(backend, reason="the onnx extra is not installed")
    observed_frames = 2 if predictor == OBSERVED3_PREDICTOR else None
    torch_backend = StreamingForecaster.from_run(
        "models", predictor=predictor, observed_frames=observed_frames
    )
    ort_backend = StreamingForecaster(
        torch_backend.params,
        torch_backend.segmenter,
        torch_backend.predictor,
        backend=backend,
    )
    if observed_frames is not None:  # a network exported for 3 frames cannot observe 2
        exported = StreamingForecaster.from_run("models", predictor=predictor, backend=backend)
        with pytest.raises(ConfigError, match="already exported for 3 observed frames"):
            StreamingForecaster(
                exported.params, exported.segmenter, exported.predictor, observed_frames=2
            )
    assert ort_backend.segmenter.net.parity <= 1e-4
    assert ort_backend.predictor.family.parity <= 1e-4
    # the modules passed in are untouched (the backend works on copies)
    assert type(torch_backend.predictor.family).__name__ in ("DoubleProngFamily", "PredNetFamily")
    assert isinstance(torch_backend.segmenter.net, torch.nn.Module)
    assert type(torch_backend.segmenter.net).__name__ != "OnnxSegmenterNetwork"
    forecasts = 0
    for a, b in zip(stream(torch_backend, segments[0]), stream(ort_backend, segments[0])):
        np.testing.assert_array_equal(a.sgm, b.sgm)
        if a.dynamic_probability is not None:
            np.testing.assert_allclose(a.dynamic_probability, b.dynamic_probability, atol=1e-4)
        if a.future is not None:
            forecasts += 1
            np.testing.assert_allclose(a.future_own_frames, b.future_own_frames, atol=1e-4)
            np.testing.assert_allclose(a.future, b.future, atol=1e-4)
    assert forecasts == 12 - (torch_backend.observed - 1)  # 12 sweeps, a forecast from the 2nd
