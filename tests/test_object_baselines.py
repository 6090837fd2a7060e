"""The baselines that move other road users: hand-built windows with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynocc.baselines import BASELINE_KINDS, OBJECT_BASELINES, constant_velocity_last_frame
from dynocc.grids import GridSpec
from dynocc.grids.raytrace import ego_footprint_mask
from dynocc.object_baselines import (
    constant_velocity_objects,
    constant_velocity_objects_labelled,
    constant_velocity_objects_registered,
    registered_tracks,
)
from dynocc.object_tracks import object_tracks_from_labels, object_tracks_from_masks

SPEC = GridSpec(size=40)  # 13.3 m a side; the ego covers rows 6..22, columns 17..22
RES = SPEC.resolution_m
LENGTH, OBSERVED = 8, 4
EGO = ego_footprint_mask(SPEC)
VACATED = (0.1, 0.8)
FREE = (0.0, 0.95)
OBJECT = (0.9, 0.05)  # masses of an object's cells
ONE_CELL_MPS = RES / 0.1  # one cell per 0.1 s frame


def _pose(x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    pose[:2, 3] = x, y
    return pose


def _background(seed: int = 0) -> np.ndarray:
    """``(2, H, W)`` float32 masses: free ground with a few static occupied cells."""
    rng = np.random.default_rng(seed)
    masses = np.zeros((2, *SPEC.shape), np.float32)
    masses[1] = 0.7
    walls = rng.random(SPEC.shape) < 0.1
    masses[0][walls], masses[1][walls] = 0.8, 0.1
    return masses


def _blob_window(blobs, poses=None, seed: int = 0):
    """A window with square blobs of occupied cells: ``blobs`` is a list of ``(row, col,
    drow, dcol)``, a 2 x 2 blob at ``(row, col)`` in frame 0 moving ``(drow, dcol)`` cells
    per frame in the vehicle grids. Returns ``(masses (T, 2, H, W), poses, masks (T, H, W),
    cells (T, n, H, W))``."""
    background = _background(seed)
    masses = np.repeat(background[None], LENGTH, axis=0)
    cells = np.zeros((LENGTH, len(blobs), *SPEC.shape), bool)
    for t in range(LENGTH):
        for b, (row, col, drow, dcol) in enumerate(blobs):
            r, c = row + drow * t, col + dcol * t
            cells[t, b, r : r + 2, c : c + 2] = True
            masses[t, 0][cells[t, b]], masses[t, 1][cells[t, b]] = OBJECT
    poses = np.stack([_pose() for _ in range(LENGTH)]) if poses is None else poses
    return masses, poses, cells.any(axis=1), cells


def _expected_moves(last: np.ndarray, moves) -> tuple[np.ndarray, np.ndarray]:
    """The forecast of a standing ego with blobs ``moves`` = ``[(cells (H, W) at k-1, drow,
    dcol)]`` moving whole cells per frame: vacated cells free, the blob stamped ahead, the
    ego footprint as last; and the backward flow in metres on the stamped cells."""
    steps = LENGTH - OBSERVED
    masses = np.repeat(last[None], steps, axis=0).copy()
    flow = np.zeros((steps, 2, *SPEC.shape), np.float32)
    for n in range(1, steps + 1):
        for cells, _, _ in moves:
            masses[n - 1][0][cells], masses[n - 1][1][cells] = FREE
        for cells, drow, dcol in moves:
            moved = np.roll(cells, (drow * n, dcol * n), axis=(0, 1))
            masses[n - 1][0][moved], masses[n - 1][1][moved] = OBJECT
            # a row down is x - RES, a column right is y - RES: the backward flow points back
            flow[n - 1][0][moved], flow[n - 1][1][moved] = drow * RES, dcol * RES
        masses[n - 1][:, EGO] = last[:, EGO]
    return masses, flow


def _options():
    return dict(
        observed=OBSERVED, resolution_m=RES, ego_mask=EGO, vacated=VACATED, free_masses=FREE
    )


def test_a_blob_moving_a_cell_per_frame_is_forecast_exactly_by_both_baselines():
    masses, poses, masks, cells = _blob_window([(26, 3, 0, 1)])  # moving right: -y
    expected, expected_flow = _expected_moves(
        masses[OBSERVED - 1], [(cells[OBSERVED - 1, 0], 0, 1)]
    )
    forecast, flow = constant_velocity_objects(masses, poses, masks, **_options())
    np.testing.assert_allclose(forecast, expected, atol=1e-6)
    np.testing.assert_allclose(flow, expected_flow, atol=1e-6)
    registered, registered_flow = constant_velocity_objects_registered(
        masses, poses, masks, **_options()
    )
    np.testing.assert_allclose(registered, expected, atol=1e-6)
    np.testing.assert_allclose(registered_flow, expected_flow, atol=1e-6)
    # the cells the blob left are free in every future frame
    left = cells[OBSERVED - 1, 0] & ~np.roll(cells[OBSERVED - 1, 0], 1, axis=1)
    assert np.allclose(forecast[:, 0][:, left], 0.0) and np.allclose(forecast[:, 1][:, left], 0.95)

    object_id = np.full((LENGTH, *SPEC.shape), -1, np.int32)
    true_flow = np.zeros((LENGTH, 2, *SPEC.shape), np.float32)
    last_cells = cells[OBSERVED - 1, 0]
    box = np.roll(last_cells, (-1, -1), axis=(0, 1)) | np.roll(last_cells, (1, 1), axis=(0, 1))
    object_id[OBSERVED - 1][last_cells | box] = 7  # the box covers free cells around it too
    true_flow[OBSERVED - 1, 1][last_cells | box] = RES  # it was one cell to the left
    labelled, labelled_flow = constant_velocity_objects_labelled(
        masses, poses, object_id, true_flow, **_options()
    )
    np.testing.assert_allclose(labelled, expected, atol=1e-6)
    np.testing.assert_allclose(labelled_flow, expected_flow, atol=1e-6)


def _growing_mask_window():
    """A 2 x 4 car driving forward 1 cell per frame in its vehicle grids under an ego
    driving forward 1 cell per frame (2 cells per frame over ground), its mask the rear 3
    of its 4 rows in the frames before the last observed one and the whole car there.
    Returns ``(masses (T, 2, H, W), poses, masks (T, H, W))``."""
    masses = np.repeat(_background()[None], LENGTH, axis=0)
    masks = np.zeros((LENGTH, *SPEC.shape), bool)
    poses = np.stack([_pose(RES * t) for t in range(LENGTH)])
    for t in range(LENGTH):
        rows = slice(30 - t, 34 - t)  # row - 1 is x + RES: the car heads up its grids
        masses[t, 0][rows, 5:7], masses[t, 1][rows, 5:7] = OBJECT
        marked = slice(31 - t, 34 - t) if t < OBSERVED - 1 else rows
        masks[t][marked, 5:7] = True
    return masses, poses, masks


def test_the_registered_velocity_is_the_object_s_not_its_growing_mask_s():
    """The mask's centroid runs ahead of the car as the mask grows; the registration finds
    the car's own velocity, the unique best candidate (not a tie broken towards the
    slowest)."""
    masses, poses, masks = _growing_mask_window()
    seen = masks[:OBSERVED]
    tracks = object_tracks_from_masks(seen, poses[:OBSERVED], SPEC)
    (centroid,) = tracks
    (registered,) = registered_tracks(tracks, masses[:OBSERVED], poses[:OBSERVED], seen, SPEC)
    true_mps = np.array([2 * ONE_CELL_MPS, 0.0])  # over ground, vehicle axes (x forward)
    np.testing.assert_allclose(registered.velocity_mps, true_mps, atol=1e-6)
    assert np.array_equal(registered.cells, centroid.cells)
    assert np.linalg.norm(centroid.velocity_mps - true_mps) > 0.1 * ONE_CELL_MPS


def test_the_registration_reads_a_nan_mass_as_none_and_refuses_overlapping_tracks():
    masses, poses, masks = _growing_mask_window()
    seen = masks[:OBSERVED]
    tracks = object_tracks_from_masks(seen, poses[:OBSERVED], SPEC)
    noisy = masses[:OBSERVED].copy()
    noisy[0, 0, 33, 5] = np.nan  # a cell of the car's path back
    (registered,) = registered_tracks(tracks, noisy, poses[:OBSERVED], seen, SPEC)
    assert np.isfinite(registered.velocity_mps).all()
    np.testing.assert_allclose(registered.velocity_mps, [2 * ONE_CELL_MPS, 0.0], atol=1e-6)
    with pytest.raises(ValueError, match="shares cells"):
        registered_tracks(tracks * 2, masses[:OBSERVED], poses[:OBSERVED], seen, SPEC)


def test_without_moving_objects_both_equal_the_border_vacated_copy_bit_for_bit():
    masses, _, _, _ = _blob_window([])
    masses = masses + np.random.default_rng(3).uniform(0, 0.04, masses.shape).astype(np.float32)
    poses = np.stack([_pose(0.37 * t, 0.05 * t, 0.03 * t) for t in range(LENGTH)])
    want = constant_velocity_last_frame(
        masses, poses, OBSERVED, RES, ego_mask=EGO, outside="border", vacated=VACATED
    )
    none = np.zeros((LENGTH, *SPEC.shape), bool)
    got, flow = constant_velocity_objects(masses, poses, none, **_options())
    assert got.dtype == want.dtype and np.array_equal(got, want) and not flow.any()
    ids = np.full((LENGTH, *SPEC.shape), -1, np.int32)
    got, flow = constant_velocity_objects_labelled(
        masses, poses, ids, np.zeros((LENGTH, 2, *SPEC.shape), np.float32), **_options()
    )
    assert np.array_equal(got, want) and not flow.any()
    # an object slower than the dynamic threshold stays where it is
    ids[OBSERVED - 1, 30:32, 5:7] = 3
    slow = np.zeros((LENGTH, 2, *SPEC.shape), np.float32)
    slow[OBSERVED - 1, 0, 30:32, 5:7] = 0.05  # 0.5 m/s
    got, flow = constant_velocity_objects_labelled(masses, poses, ids, slow, **_options())
    assert np.array_equal(got, want) and not flow.any()


def test_an_object_standing_still_under_a_moving_ego_has_no_velocity():
    # the ego drives forward a cell per frame: the standing blob slides a row down per frame
    poses = np.stack([_pose(RES * t) for t in range(LENGTH)])
    masses, _, masks, _ = _blob_window([(12, 4, 1, 0)], poses=poses)
    tracks = object_tracks_from_masks(masks[:OBSERVED], poses[:OBSERVED], SPEC)
    assert len(tracks) == 1 and tracks[0].frames == OBSERVED
    np.testing.assert_allclose(tracks[0].velocity_mps, 0.0, atol=1e-9)
    got, flow = constant_velocity_objects(masses, poses, masks, **_options())
    want = constant_velocity_last_frame(
        masses, poses, OBSERVED, RES, ego_mask=EGO, outside="border", vacated=VACATED
    )
    assert np.array_equal(got, want) and not flow.any()


def test_two_objects_approaching_each_other_are_associated_one_to_one():
    # 1.3 m apart across, closing 2 cells per frame: within the gate of each other
    blobs = [(26, 3, 0, 1), (30, 14, 0, -1)]
    masses, poses, masks, cells = _blob_window(blobs)
    tracks = object_tracks_from_masks(masks[:OBSERVED], poses[:OBSERVED], SPEC)
    assert len(tracks) == 2
    by_column = sorted(tracks, key=lambda t: np.nonzero(t.cells)[1].min())
    for track, b in zip(by_column, (0, 1)):
        assert np.array_equal(track.cells, cells[OBSERVED - 1, b])
        vy = -blobs[b][3] * ONE_CELL_MPS  # a column right is y - RES
        np.testing.assert_allclose(track.velocity_mps, (0.0, vy), atol=1e-9)
    forecast, flow = constant_velocity_objects(masses, poses, masks, **_options())
    moves = [(cells[OBSERVED - 1, b], 0, blobs[b][3]) for b in (0, 1)]
    expected, expected_flow = _expected_moves(masses[OBSERVED - 1], moves)
    np.testing.assert_allclose(forecast, expected, atol=1e-6)
    np.testing.assert_allclose(flow, expected_flow, atol=1e-6)


def test_labelled_tracks_take_the_median_flow_of_their_occupied_cells():
    ids = np.full(SPEC.shape, -1)
    ids[2:5, 2:5] = 4
    ids[10:12, 10:12] = 9  # no occupied cell: left out
    flow = np.zeros((2, *SPEC.shape))
    flow[:, 2:5, 2:5] = np.array([-0.5, 0.2])[:, None, None]
    flow[:, 2, 2] = np.nan  # unknown flow is skipped
    occupied = np.zeros(SPEC.shape, bool)
    occupied[3:5, 3:5] = True
    (track,) = object_tracks_from_labels(ids, flow, occupied)
    np.testing.assert_allclose(track.velocity_mps, (5.0, -2.0))
    assert np.array_equal(track.cells, occupied)


def test_the_baseline_module_runs_every_object_kind_on_a_batch():
    from dynocc.lit.evaluation import BaselineModule

    assert set(OBJECT_BASELINES) <= set(BASELINE_KINDS)
    masses, poses, masks, cells = _blob_window([(26, 3, 0, 1)])
    object_id = np.where(cells[:, 0], 5, -1).astype(np.int32)
    true_flow = np.zeros((LENGTH, 2, *SPEC.shape), np.float32)
    true_flow[:, 1][cells[:, 0]] = RES
    batch = {
        "masses": torch.from_numpy(masses)[None],
        "poses": torch.from_numpy(poses)[None],
        "mask": torch.from_numpy(masks[:, None].astype(np.float32))[None],
        "object_id": torch.from_numpy(object_id)[None],
        "flow": torch.from_numpy(true_flow)[None],
    }
    want, want_flow = constant_velocity_objects(masses, poses, masks, **_options())
    for kind, source in (
        ("constant_velocity_objects", "predicted"),
        ("constant_velocity_objects_labelled", None),
    ):
        module = BaselineModule(
            kind, observed=OBSERVED, resolution_m=RES, vacated_masses=VACATED, free_masses=FREE
        )
        assert module.mask_source == source
        got, flow = module.forecast_with_flow(batch)
        assert got.dtype == torch.float32 and flow.shape == (1, LENGTH - OBSERVED, 2, 40, 40)
        np.testing.assert_allclose(got[0].numpy(), want, atol=1e-6)
        np.testing.assert_allclose(flow[0].numpy(), want_flow, atol=1e-6)
        assert torch.equal(module.predict_future(batch), got)
        assert module.metric_context(batch, flow) is None  # no motion keys: n/a
    # the registered kind through the module, where its velocity differs from the centroid's
    grown_masses, grown_poses, grown_masks = _growing_mask_window()
    grown = {
        "masses": torch.from_numpy(grown_masses)[None],
        "poses": torch.from_numpy(grown_poses)[None],
        "mask": torch.from_numpy(grown_masks[:, None].astype(np.float32))[None],
    }
    registered = BaselineModule(
        "constant_velocity_objects_registered",
        observed=OBSERVED,
        resolution_m=RES,
        vacated_masses=VACATED,
        free_masses=FREE,
    )
    assert registered.mask_source == "predicted"
    got, flow = registered.forecast_with_flow(grown)
    want, want_flow = constant_velocity_objects_registered(
        grown_masses, grown_poses, grown_masks, **_options()
    )
    np.testing.assert_allclose(got[0].numpy(), want, atol=1e-6)
    np.testing.assert_allclose(flow[0].numpy(), want_flow, atol=1e-6)
    centroid, _ = constant_velocity_objects(grown_masses, grown_poses, grown_masks, **_options())
    assert not np.allclose(want, centroid, atol=1e-3)
    copy = BaselineModule("constant_velocity_last_frame_border")
    assert copy.mask_source is None and copy.forecast_with_flow(grown)[1] is None
    with pytest.raises(ValueError, match="free_masses are needed"):
        BaselineModule("constant_velocity_objects", vacated_masses=VACATED)
    with pytest.raises(ValueError, match="free_masses are needed"):
        BaselineModule("last_frame", free_masses=FREE)
    labelled = BaselineModule(
        "constant_velocity_objects_labelled",
        vacated_masses=VACATED,
        free_masses=FREE,
        observed=OBSERVED,
        resolution_m=RES,
    )
    with pytest.raises(ValueError, match="motion labels"):
        labelled.forecast_with_flow({k: batch[k] for k in ("masses", "poses", "mask")})


def test_trainer_test_scores_the_labelled_baselines_flow_and_no_flow_for_a_copy():
    """Through ``Trainer.test`` on a motion batch: the labelled baseline forecasts the blob's
    flow exactly (EPE 0) and overlaps its true cells better than the copy, whose flow EPE is
    n/a."""
    import lightning as L

    from dynocc.grids import Cell
    from dynocc.lit.evaluation import BaselineModule

    masses, poses, masks, cells = _blob_window([(26, 3, 0, 1)])
    sgm = np.where(masses[:, 0] > 0.5, Cell.OCCUPIED, Cell.FREE).astype(np.uint8)
    object_id = np.where(cells[:, 0], 5, -1).astype(np.int32)
    true_flow = np.zeros((LENGTH, 2, *SPEC.shape), np.float32)
    true_flow[:, 1][cells[:, 0]] = RES
    item = {
        "masses": torch.from_numpy(masses),
        "poses": torch.from_numpy(poses),
        "mask": torch.zeros(LENGTH, 1, *SPEC.shape),
        "true_mask": torch.from_numpy(masks[:, None].astype(np.float32)),
        "sgm": torch.from_numpy(sgm),
        "flow": torch.from_numpy(true_flow),
        "object_id": torch.from_numpy(object_id),
        "motion_labels": torch.tensor(True),
    }
    loader = torch.utils.data.DataLoader([item], batch_size=1)
    summaries = {}
    for kind, extra in (
        ("constant_velocity_objects_labelled", {"vacated_masses": VACATED, "free_masses": FREE}),
        ("constant_velocity_last_frame_border_vacated", {"vacated_masses": VACATED}),
    ):
        module = BaselineModule(kind, observed=OBSERVED, resolution_m=RES, **extra)
        trainer = L.Trainer(
            accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False
        )
        trainer.test(module, dataloaders=loader, verbose=False)
        summaries[kind] = module.test_summary
    moved, copy = summaries.values()
    assert float(moved["flow_epe"]) == pytest.approx(0.0, abs=1e-6)
    assert np.isnan(float(copy["flow_epe"]))
    assert float(moved["moving_soft_iou"]) > float(copy["moving_soft_iou"]) + 0.3


def test_the_forecast_flow_turns_with_the_frame_it_is_drawn_in():
    """The ego turned left by a quarter turn (old vehicle points map into the new frame by a
    -90 degree rotation): the vector of a cell ahead moves with its cell to the right and
    turns with it, forward becoming rightward (dy < 0)."""
    from dynocc.grids.warp import se2_matrix
    from dynocc.object_baselines import _flow_into_frame

    flow = np.zeros((2, *SPEC.shape))
    x, y = SPEC.cell_centers()
    row, col = 5, 20  # ahead of the ego, just left of the centre line
    flow[:, row, col] = (1.0, 0.0)
    # the new frame is the old one turned by +90 degrees: old points map by R(-90)
    turned = _flow_into_frame(flow, se2_matrix(0.0, 0.0, -np.pi / 2), SPEC)
    new_row, new_col = SPEC.cell_of(y[row, col], -x[row, col])
    assert np.count_nonzero(turned.any(axis=0)) == 1
    np.testing.assert_allclose(turned[:, new_row, new_col], (0.0, -1.0), atol=1e-12)


def test_both_object_rows_forecast_the_stored_flow_of_a_store_window(tmp_path):
    """From a written store through the evaluation's window dataset (``motion=True``): both
    object baselines forecast the blob's flow exactly, on every test window."""
    import lightning as L

    from dynocc.grids import Cell
    from dynocc.lit.evaluation import BaselineModule
    from dynocc.lit.predictor_data import PredictorDataModule
    from dynocc.store.grids import SegmentGrids, write_manifest, write_segment_grids

    frames = 2 * LENGTH
    background = _background(5)
    eogm = np.repeat(background[None], frames, axis=0)
    dynamic = np.zeros((frames, *SPEC.shape), bool)
    for t in range(frames):
        dynamic[t, 26:28, 2 + t : 4 + t] = True
    eogm[:, 0][dynamic], eogm[:, 1][dynamic] = OBJECT
    flow = np.zeros((frames, 2, *SPEC.shape), np.float16)
    flow[:, 1][dynamic] = RES
    segment = SegmentGrids(
        name="drive",
        timestamps_us=np.arange(frames, dtype=np.int64) * 100_000,
        poses=np.tile(np.eye(4), (frames, 1, 1)),
        sgm=np.where(eogm[:, 0] > 0.5, Cell.OCCUPIED, Cell.FREE).astype(np.uint8),
        eogm=eogm.astype(np.float16),
        dynamic_mask=dynamic,
        rgm=np.zeros((frames, 1, *SPEC.shape), np.uint8),
        rgm_offsets=np.array([1], np.int64),
        rgm_valid=np.ones((frames, 1), bool),
        resolution_m=RES,
        flow=flow,
        object_id=np.where(dynamic, 2, -1).astype(np.int32),
        motion_labels=True,
    )
    write_segment_grids(tmp_path / "segments" / "drive.npz", segment)
    entry = {"name": "drive", "file": "segments/drive.npz", "frames": frames, "split": "test"}
    write_manifest(tmp_path / "manifest.json", [{**entry, "motion_labels": True}])
    data = PredictorDataModule(
        tmp_path,
        window=LENGTH,
        batch_size=2,
        mask_source="gt",
        require_dynamic=False,
        motion=True,
    )
    for kind in OBJECT_BASELINES:
        module = BaselineModule(
            kind, observed=OBSERVED, resolution_m=RES, vacated_masses=VACATED, free_masses=FREE
        )
        trainer = L.Trainer(
            accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False
        )
        trainer.test(module, datamodule=data, verbose=False)
        assert module.test_per_sequence["flow_epe"].shape[0] == 2, kind
        assert float(module.test_summary["flow_epe"]) == pytest.approx(0.0, abs=1e-3), kind
