"""The motion metrics (:mod:`dynocc.metrics.prediction`, group ``"motion"``) and their context
(:mod:`dynocc.metrics.context`) on hand-built grids with known answers: a box moved exactly,
a copy that leaves a ghost, a smear, an empty region, a window without moving cells; the
PR-AUC of a perfect and of a constant classifier; the end-point error of a known shift; the
accumulator with and without a context, and the NaN-aware summaries."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dynocc.grids import Cell, GridSpec
from dynocc.grids.warp import relative_se2, se2_matrix, warp_classes
from dynocc.metrics import (
    MetricContext,
    OccupancyPredictionMetrics,
    motion_context,
    prediction_metrics,
    sequence_metrics,
    summarize,
)
from dynocc.metrics.occupancy import standard_error

MOTION = (
    "moving_soft_iou",
    "moving_soft_iou_1s",
    "moving_mse",
    "occupancy_auc",
    "occupancy_soft_iou",
    "flow_epe",
)


def metric(name):
    (found,) = [m for m in prediction_metrics() if m.name == name]
    return found


def context(moving, ghost=None, observed=None, occupied=None, **extra) -> MetricContext:
    """A numpy context of ``(B, S, H, W)`` masks (ghost / observed default to none / all)."""
    moving = np.asarray(moving, np.float64)
    return MetricContext(
        moving=moving,
        ghost=np.zeros_like(moving) if ghost is None else np.asarray(ghost, np.float64),
        observed=np.ones_like(moving) if observed is None else np.asarray(observed, np.float64),
        occupied=moving if occupied is None else np.asarray(occupied, np.float64),
        true_flow=extra.get("true_flow"),
        object_id=extra.get("object_id"),
        pred_flow=extra.get("pred_flow"),
        motion_labels=np.asarray(extra.get("motion_labels", [True] * moving.shape[0])),
    )


def box(rows, cols, size=8) -> np.ndarray:
    """``(1, 1, size, size)`` 0 / 1 grid, 1 on ``rows x cols`` (slices)."""
    grid = np.zeros((1, 1, size, size))
    grid[..., rows, cols] = 1.0
    return grid


OLD = box(slice(3, 5), slice(1, 3))  # a 2 x 2 box at columns 1-2 ...
NEW = box(slice(3, 5), slice(2, 4))  # ... moved one cell to columns 2-3


def values(name, pred_p, target_p, ctx):
    return metric(name).evaluate(pred_p, target_p, ctx.moving, ctx)


# ----------------------------------------------------------------------------- moving cells


def test_a_box_moved_exactly_scores_one_and_no_error():
    ctx = context(NEW, ghost=OLD)
    assert values("moving_soft_iou", NEW, NEW, ctx)[0, 0] == 1.0
    assert values("moving_mse", NEW, NEW, ctx)[0, 0] == 0.0


def test_a_copy_that_stands_still_scores_the_overlap_of_old_and_new_positions():
    ctx = context(NEW, ghost=OLD)
    overlap = (OLD * NEW).sum() / np.maximum(OLD, NEW).sum()  # 2 / 6 cells
    assert values("moving_soft_iou", OLD, NEW, ctx)[0, 0] == pytest.approx(overlap)
    assert overlap == pytest.approx(1 / 3)
    # the squared error counts the ghost (2 cells) and the miss (2 cells) of 6 in R
    assert values("moving_mse", OLD, NEW, ctx)[0, 0] == pytest.approx(4 / 6)
    # the paper's dynamic MSE sees the miss only, over all 64 cells
    assert metric("dynamic_mse").evaluate(OLD, NEW, NEW, ctx)[0, 0] == pytest.approx(2 / 64)


def test_a_smear_over_old_and_new_positions():
    smear = 0.5 * np.maximum(OLD, NEW)
    ctx = context(NEW, ghost=OLD)
    # Σ p D = 0.5 * 4, Σ p = 0.5 * 6, Σ D = 4
    assert values("moving_soft_iou", smear, NEW, ctx)[0, 0] == pytest.approx(2 / (3 + 4 - 2))
    assert values("moving_mse", smear, NEW, ctx)[0, 0] == pytest.approx(0.25)


def test_an_empty_region_is_not_applicable_never_zero():
    empty = np.zeros_like(NEW)
    ctx = context(empty)
    for name in ("moving_soft_iou", "moving_mse"):
        assert np.isnan(values(name, OLD, NEW, ctx)[0, 0]), name
    # only cells outside R_k carry probability or error: they do not count
    ctx = context(NEW, ghost=OLD)
    away = box(slice(6, 8), slice(6, 8))
    assert values("moving_mse", NEW + away, NEW, ctx)[0, 0] == 0.0
    # a region holding the ghost only: no true mover, so any occupancy there scores 0
    ctx = context(empty, ghost=OLD)
    assert values("moving_soft_iou", OLD, empty, ctx)[0, 0] == 0.0


def test_the_one_second_value_is_step_ten_only():
    steps = 12
    moving = np.repeat(NEW, steps, axis=1)
    ghost = np.repeat(OLD, steps, axis=1)
    pred = moving.copy()
    pred[:, 9] = OLD[:, 0]  # a copy at 1.0 s, exact elsewhere
    ctx = context(moving, ghost=ghost)
    one_second = values("moving_soft_iou_1s", pred, moving, ctx)
    assert one_second.shape == (1, steps)
    assert one_second[0, 9] == pytest.approx(1 / 3)
    assert np.isnan(np.delete(one_second[0], 9)).all()
    assert summarize(one_second)["mean"] == pytest.approx(1 / 3)
    assert not metric("moving_soft_iou_1s").per_horizon and metric("moving_soft_iou").per_horizon
    short = context(moving[:, :5], ghost=ghost[:, :5])
    assert np.isnan(values("moving_soft_iou_1s", pred[:, :5], moving[:, :5], short)).all()


# ----------------------------------------------------------------------------- occupancy


def brute_force_pr_auc(p, positive):
    """The interpolated PR-AUC over 100 thresholds, one threshold at a time (numpy)."""
    recall, precision = [], []
    for i in range(100):
        chosen = p >= i / 100
        tp = (chosen & positive).sum()
        recall.append(tp / positive.sum())
        precision.append(tp / chosen.sum() if chosen.any() else 0.0)
    order = np.argsort(recall, kind="stable")
    recall, precision = np.asarray(recall)[order], np.asarray(precision)[order]
    area, previous = 0.0, 0.0
    for n in range(100):
        area += (recall[n] - previous) * precision[recall >= recall[n]].max()
        previous = recall[n]
    return area


def test_pr_auc_of_a_perfect_a_constant_and_a_noisy_classifier():
    rng = np.random.default_rng(0)
    occupied = (rng.uniform(size=(1, 3, 8, 8)) < 0.3).astype(float)
    observed = (rng.uniform(size=occupied.shape) < 0.8).astype(float)
    observed[..., 0, 0], occupied[..., 0, 0] = 1.0, 1.0  # at least one positive per frame
    ctx = context(occupied, observed=observed, occupied=occupied)
    auc = values("occupancy_auc", occupied, occupied, ctx)
    np.testing.assert_array_equal(auc, 1.0)
    base_rate = (occupied * observed).sum(axis=(-2, -1)) / observed.sum(axis=(-2, -1))
    for level in (0.0, 0.37, 1.0):
        constant = np.full_like(occupied, level)
        auc = values("occupancy_auc", constant, occupied, ctx)
        np.testing.assert_allclose(auc, base_rate, rtol=1e-12)
    noisy = np.clip(occupied * 0.6 + rng.uniform(0, 0.5, occupied.shape), 0, 1)
    noisy[..., 1, 1] = 0.5  # on a threshold exactly
    auc = values("occupancy_auc", noisy, occupied, ctx)
    for s in range(3):
        seen = observed[0, s] > 0
        expected = brute_force_pr_auc(noisy[0, s][seen], occupied[0, s][seen] > 0)
        assert auc[0, s] == pytest.approx(expected, rel=1e-12)


def test_occupancy_metrics_count_only_the_observed_cells():
    occupied = NEW
    observed = np.maximum(NEW, box(slice(0, 2), slice(0, 8)))  # the box and two free rows
    ctx = context(NEW, observed=observed, occupied=occupied)
    unseen_clutter = occupied + box(slice(6, 8), slice(0, 8))  # not observed: not counted
    assert values("occupancy_soft_iou", unseen_clutter, occupied, ctx)[0, 0] == 1.0
    assert values("occupancy_auc", unseen_clutter, occupied, ctx)[0, 0] == 1.0
    half = 0.5 * observed  # Σ p y = 2, Σ p = 10, Σ y = 4
    assert values("occupancy_soft_iou", half, occupied, ctx)[0, 0] == pytest.approx(2 / 12)
    nothing = context(NEW, observed=np.zeros_like(NEW), occupied=np.zeros_like(NEW))
    assert np.isnan(values("occupancy_soft_iou", NEW, NEW, nothing)[0, 0])
    free_only = context(NEW, observed=observed, occupied=np.zeros_like(NEW))
    assert np.isnan(values("occupancy_auc", NEW, NEW, free_only)[0, 0])


# ----------------------------------------------------------------------------- flow


def flows():
    """True flow: the box moved 1 m forward (backward flow -1 m along x); an unlabelled
    mover (id -1) and a cell of unknown flow that must not count."""
    moving = np.maximum(NEW, box(slice(0, 1), slice(6, 8)))
    object_id = np.where(NEW > 0, 7, -1).astype(np.int32)
    true_flow = np.zeros((1, 1, 2, 8, 8))
    true_flow[:, :, 0] = -1.0 * NEW
    true_flow[:, :, :, 3, 3] = np.nan
    return moving, object_id, true_flow


def test_the_end_point_error_of_a_known_shift_is_its_length():
    moving, object_id, true_flow = flows()
    pred_flow = np.nan_to_num(true_flow) + np.array([0.3, -0.4])[None, None, :, None, None]
    ctx = context(moving, true_flow=true_flow, object_id=object_id, pred_flow=pred_flow)
    assert values("flow_epe", NEW, NEW, ctx)[0, 0] == pytest.approx(0.5)
    still = context(moving, true_flow=true_flow, object_id=object_id, pred_flow=0 * pred_flow)
    assert values("flow_epe", NEW, NEW, still)[0, 0] == pytest.approx(1.0)


def test_the_end_point_error_is_not_applicable_without_flows_or_labels():
    moving, object_id, true_flow = flows()
    no_forecast = context(moving, true_flow=true_flow, object_id=object_id)
    assert np.isnan(values("flow_epe", NEW, NEW, no_forecast)[0, 0])
    no_labels = context(moving, pred_flow=np.zeros_like(true_flow))
    assert np.isnan(values("flow_epe", NEW, NEW, no_labels)[0, 0])
    unlabelled = context(
        moving,
        true_flow=true_flow,
        object_id=object_id,
        pred_flow=np.zeros_like(true_flow),
        motion_labels=[False],
    )
    assert np.isnan(values("flow_epe", NEW, NEW, unlabelled)[0, 0])
    nobody = context(
        np.zeros_like(NEW),
        true_flow=true_flow,
        object_id=object_id,
        pred_flow=np.zeros_like(true_flow),
    )
    assert np.isnan(values("flow_epe", NEW, NEW, nobody)[0, 0])


# ----------------------------------------------------------------------------- the context


def test_motion_context_carries_the_last_moving_cells_by_the_recorded_poses():
    rng = np.random.default_rng(3)
    spec = GridSpec(size=16, resolution_m=0.5)
    batch_size, frames, k0 = 2, 6, 3
    poses = np.tile(np.eye(4), (batch_size, frames, 1, 1))
    for b in range(batch_size):
        for t in range(frames):
            planar = se2_matrix(0.9 * t, 0.2 * t * b, 0.05 * t * (b + 1))
            poses[b, t, :2, :2], poses[b, t, :2, 3] = planar[:2, :2], planar[:2, 2]
    true_mask = rng.uniform(size=(batch_size, frames, 1, 16, 16)) < 0.2
    sgm = rng.integers(0, 4, size=(batch_size, frames, 16, 16)).astype(np.uint8)
    batch = {
        "true_mask": torch.from_numpy(true_mask.astype(np.float32)),
        "poses": torch.from_numpy(poses),
        "sgm": torch.from_numpy(sgm),
        "flow": torch.zeros(batch_size, frames, 2, 16, 16),
        "object_id": torch.full((batch_size, frames, 16, 16), -1, dtype=torch.int32),
        "motion_labels": torch.tensor([True, False]),
    }
    ctx = motion_context(batch, k0, spec.resolution_m)
    assert ctx.steps == frames - k0 and ctx.moving.dtype == torch.float64
    for b in range(batch_size):
        for s, t in enumerate(range(k0, frames)):
            transform = relative_se2(poses[b, k0 - 1], poses[b, t])
            last = true_mask[b, k0 - 1, 0].astype(np.uint8)
            expected = warp_classes(last, transform, spec, fill=0)
            np.testing.assert_array_equal(ctx.ghost[b, s].numpy(), expected)
    np.testing.assert_array_equal(ctx.moving.numpy(), true_mask[:, k0:, 0])
    np.testing.assert_array_equal(ctx.occupied.numpy(), sgm[:, k0:] == Cell.OCCUPIED)
    observed = (sgm[:, k0:] == Cell.OCCUPIED) | (sgm[:, k0:] == Cell.FREE)
    np.testing.assert_array_equal(ctx.observed.numpy(), observed)
    assert ctx.true_flow.shape == (batch_size, frames - k0, 2, 16, 16) and ctx.pred_flow is None
    assert ctx.motion_labels.tolist() == [True, False]
    unlabelled = motion_context({**batch, "motion_labels": torch.tensor([False, False])}, k0, 0.5)
    assert unlabelled.true_flow is None and unlabelled.object_id is None
    with pytest.raises(ValueError, match="pred_flow"):
        motion_context(batch, k0, 0.5, pred_flow=torch.zeros(batch_size, 2, 2, 16, 16))
    with pytest.raises(KeyError, match="sgm"):
        motion_context({k: v for k, v in batch.items() if k != "sgm"}, k0, 0.5)


# ----------------------------------------------------------------------------- accumulation


def masses_of(p) -> torch.Tensor:
    """eOGM masses ``(..., 2, H, W)`` whose occupancy probability is ``p`` (m_O + m_F = 1)."""
    p = torch.as_tensor(p, dtype=torch.float64)
    return torch.stack([p, 1 - p], dim=-3)


def test_the_accumulator_with_a_context_and_without_one():
    moving = np.concatenate([np.repeat(NEW, 3, axis=1), np.zeros((1, 3, 8, 8))])  # B = 2
    ghost = np.concatenate([np.repeat(OLD, 3, axis=1), np.zeros((1, 3, 8, 8))])
    pred = np.concatenate([np.repeat(OLD, 3, axis=1), np.repeat(OLD, 3, axis=1)])
    ctx = context(moving, ghost=ghost)
    with_context = OccupancyPredictionMetrics()
    with_context.update(masses_of(pred), masses_of(moving), torch.from_numpy(moving), ctx)
    result = with_context.compute()
    # window 1 is the copy, window 2 has no moving cell at all: n/a, not 0
    per_sequence = with_context.per_sequence()["moving_soft_iou"].numpy()
    np.testing.assert_allclose(per_sequence[0], 1 / 3)
    assert np.isnan(per_sequence[1]).all()
    assert float(result["moving_soft_iou"]) == pytest.approx(1 / 3)
    assert math.isnan(float(result["moving_soft_iou_se"]))  # one window with a value
    assert np.isnan(result["flow_epe_per_step"].numpy()).all()  # no flows
    pure = sequence_metrics(
        masses_of(pred), masses_of(moving), masses_of(moving)[:, :, 0], context=ctx
    )
    np.testing.assert_array_equal(pure["moving_soft_iou"], per_sequence)
    without = OccupancyPredictionMetrics()
    without.update(masses_of(pred), masses_of(moving), torch.from_numpy(moving))
    summary = without.compute()
    for name in MOTION:
        assert np.isnan(without.per_sequence()[name].numpy()).all(), name
        assert math.isnan(float(summary[name])), name
    for name in ("mse", "dynamic_mse", "image_similarity"):
        assert torch.equal(with_context.per_sequence()[name], without.per_sequence()[name])
        assert torch.equal(result[name], summary[name])


def test_the_old_metrics_are_unchanged_without_a_context():
    """The built-ins' per-step values are their expressions and their summaries the plain
    (not NaN-aware) means, bit for bit."""
    rng = np.random.default_rng(5)
    pred = torch.from_numpy(rng.uniform(size=(3, 4, 8, 8)))
    true = torch.from_numpy(rng.uniform(size=(3, 4, 8, 8)))
    mask = torch.from_numpy((rng.uniform(size=(3, 4, 8, 8)) < 0.2).astype(float))
    accumulator = OccupancyPredictionMetrics()
    accumulator.update(masses_of(pred).float(), masses_of(true).float(), mask.float())
    p = 0.5 * masses_of(pred).float().double()[:, :, 0] + 0.5 * (
        1 - masses_of(pred).float().double()[:, :, 1]
    )
    t = 0.5 * masses_of(true).float().double()[:, :, 0] + 0.5 * (
        1 - masses_of(true).float().double()[:, :, 1]
    )
    mse = (p - t).pow(2).mean(dim=(-2, -1))
    assert torch.equal(accumulator.per_sequence()["mse"], mse)
    values = mse.numpy()
    summary = accumulator.compute()
    assert float(summary["mse"]) == float(values.mean(axis=1).mean())
    assert float(summary["mse_se"]) == float(
        np.std(values.mean(axis=1), ddof=1) / np.sqrt(values.shape[0])
    )
    np.testing.assert_array_equal(summary["mse_per_step"].numpy(), values.mean(axis=0))
    plain = sequence_metrics(masses_of(pred), masses_of(true), mask)
    assert set(plain) >= set(MOTION) and all(np.isnan(plain[n]).all() for n in MOTION)


def test_the_summaries_leave_out_what_does_not_apply():
    values = np.array([[1.0, np.nan, 3.0], [np.nan, np.nan, np.nan], [4.0, 6.0, np.nan]])
    summary = summarize(values)
    assert summary["mean"] == pytest.approx((2.0 + 5.0) / 2)  # mean of the window means
    assert summary["se"] == pytest.approx(np.std([2.0, 5.0], ddof=1) / np.sqrt(2))
    np.testing.assert_allclose(summary["mean_per_step"], [2.5, 6.0, 3.0])
    se = summary["se_per_step"]
    assert se[0] == pytest.approx(np.std([1.0, 4.0], ddof=1) / np.sqrt(2))
    assert np.isnan(se[1:]).all()  # one value each
    assert math.isnan(summarize(np.full((2, 3), np.nan))["mean"])
    assert math.isnan(standard_error(np.array([np.nan, 1.0])))


def test_not_applicable_is_null_in_the_evaluation_row():
    from dynocc.stages.evaluate import _summary_row

    class Tested:  # what evaluate reads of a tested module
        test_metrics = OccupancyPredictionMetrics()

    Tested.test_metrics.update(masses_of(OLD), masses_of(NEW), torch.from_numpy(NEW))
    Tested.test_summary = {k: v.numpy() for k, v in Tested.test_metrics.compute().items()}
    row = _summary_row(Tested, 1000, 1.0)
    assert all(row[name] is None and row[f"{name}_se"] is None for name in MOTION)
    assert row["mse"] == pytest.approx(4 / 64)
