"""Learnability on synthetic motion scenes: the scenes are what they claim (seeded, boxes at
constant velocity with their true flow, the dataset's item format), the metric separates a
copy from a true-velocity forecast, and the explicit-motion family learns to move boxes
from scratch on the CPU."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import REPO_ROOT

from dynocc.data.synthetic_motion import (
    CAR_SIZE_M,
    MovingBox,
    SceneBuilder,
    SceneParams,
    SyntheticMotionDataset,
    box_masks,
)
from dynocc.grids import Cell, GridSpec
from dynocc.lit.evaluation import BaselineModule
from dynocc.lit.families import family_names
from dynocc.lit.learnability import (
    demo_settings,
    held_out_scenes,
    lr_factor,
    reference_forecasters,
    score_forecaster,
    synthetic_predictor,
    train_on_synthetic,
)

#: What a forecast that moves the boxes must reach at 1.0 s on the held-out scenes.
LEARNED_MSIOU_1S = 0.5
CONFIG = REPO_ROOT / "conf" / "predictor" / "default.yaml"
#: The explicit-motion family's run: optimiser steps of batches of 4 fresh scenes of 80 x 80
#: cells (26.7 m: a 12 m/s car's 1.5 s of motion fits, the speeds are drawn as at 96), the
#: recursive mode (every future step from the start), a linear warm-up then a cosine decay
#: (a constant rate ends noisy: more steps scored lower), the flow loss plus the occupancy
#: BCE at 0.1 with moving cells x 21 (flow alone learned more slowly). With the tracker's
#: velocity prior the family scores 0.70 / 0.80 / 0.70 (seeds 0 / 1 / 2) after 150 steps.
FLOW_STEPS = 150
FLOW_SCENES = SceneParams(size=80)
FLOW_TRAINING = dict(
    mode=2,
    lr=2e-3,
    warmup_steps=20,
    decay="cosine",
    full_weight=0.1,
    dynamic_weight=20.0,
    precision="bf16-mixed",
)


@pytest.fixture(scope="module")
def held_out():
    return held_out_scenes(16)


def car_at_10_mps(masses: str = "measurement") -> tuple[SceneBuilder, dict]:
    """One car heading +x at 10 m/s (3 cells a frame), beside a wall, away from the ego."""
    builder = SceneBuilder(SceneParams(masses=masses))
    car = MovingBox((-9.0, 6.0), CAR_SIZE_M, 0.0, (10.0, 0.0))
    wall = MovingBox((0.0, -8.0), (10.0, 0.6), 0.0, labelled=False)
    return builder, builder.scene(0, ([car], [wall]))


def test_box_masks_are_the_cells_whose_centre_is_inside():
    spec = GridSpec(size=12, resolution_m=1.0)  # cell centres at +-0.5 .. +-5.5 m
    cells = box_masks(np.array([[0.0, 0.0]]), (3.0, 1.0), 0.0, spec)[0]
    rows, cols = np.nonzero(cells)
    # |x| <= 1.5 (closed) holds the centres x = +-0.5, +-1.5 (rows 4-7), |y| <= 0.5 two columns
    assert cells.sum() == 8 and set(rows) == {4, 5, 6, 7} and set(cols) == {5, 6}
    turned = box_masks(np.array([[0.0, 0.0]]), (3.0, 1.0), np.pi / 2, spec)[0]
    np.testing.assert_array_equal(turned, cells.T)


def test_scenes_are_seeded_and_differ_between_seeds():
    first, again = SyntheticMotionDataset(2, seed=7), SyntheticMotionDataset(2, seed=7)
    a, b = first[1], again[1]
    for key, value in a.items():
        if torch.is_tensor(value):
            assert torch.equal(value, b[key]), key
    assert not torch.equal(first[0]["masses"], first[1]["masses"])


def test_items_have_the_window_dataset_format():
    item = SyntheticMotionDataset(1)[0]
    p = SceneParams()
    t, h = p.window, p.size
    expected = {
        "masses": ((t, 2, h, h), torch.float32),
        "mask": ((t, 1, h, h), torch.float32),
        "true_mask": ((t, 1, h, h), torch.float32),
        "poses": ((t, 4, 4), torch.float64),
        "sgm": ((t, h, h), torch.uint8),
        "flow": ((t, 2, h, h), torch.float32),
        "object_id": ((t, h, h), torch.int32),
        "motion_labels": ((), torch.bool),
        "fixed_masses": ((t, 2, h, h), torch.float32),
        "fixed_mask": ((t, 1, h, h), torch.float32),
        "fixed_true_mask": ((t, 1, h, h), torch.float32),
        "fixed_footprint": ((t, 1, h, h), torch.bool),
        "fixed_valid": ((t, 1, h, h), torch.bool),
    }
    for key, (shape, dtype) in expected.items():
        assert tuple(item[key].shape) == shape and item[key].dtype == dtype, key
    assert isinstance(item["segment"], str) and item["start"] == 0
    masses = item["masses"]
    assert (masses >= 0).all() and (masses.sum(1) <= 1 + 1e-6).all()
    moving = item["true_mask"][:, 0] > 0.5
    assert moving.any(dim=(1, 2)).all()  # a mover in every frame
    assert (item["sgm"][moving] == int(Cell.OCCUPIED)).all()
    assert (item["object_id"][moving] >= 0).all()


def test_static_ego_fixed_tensors_equal_the_datasets_warps():
    builder = SceneBuilder()
    item = builder.scene(3)
    exact = builder.fixed_tensors(item, exact=True)
    for key, value in exact.items():
        assert torch.allclose(item[key].float(), value.float(), atol=1e-5), key
    assert (~item["fixed_valid"] == item["fixed_footprint"]).all()


def test_flow_is_the_box_displacement_between_frames():
    builder, item = car_at_10_mps()
    spec, dt = builder.spec, builder.params.frame_period_s
    x, y = (torch.from_numpy(axis) for axis in spec.cell_centers())
    moving = item["true_mask"][:, 0] > 0.5
    centre_x = torch.stack([x[m].mean() for m in moving])
    centre_y = torch.stack([y[m].mean() for m in moving])
    # backward flow: where the box was at t - 1 minus where it is at t, -v dt = (-1, 0) m
    np.testing.assert_allclose((centre_x[:-1] - centre_x[1:]).numpy(), -1.0, atol=1e-6)
    np.testing.assert_allclose((centre_y[:-1] - centre_y[1:]).numpy(), 0.0, atol=1e-6)
    for t in range(moving.shape[0]):
        np.testing.assert_allclose(item["flow"][t, 0][moving[t]].numpy(), -10.0 * dt, atol=1e-6)
        np.testing.assert_allclose(item["flow"][t, 1][moving[t]].numpy(), 0.0)
        assert (item["flow"][t][:, ~moving[t]] == 0).all()  # the wall and free space


def test_random_movers_carry_their_own_velocity():
    builder = SceneBuilder()
    movers, _ = builder.draw_boxes(11)
    item = builder.scene(11)
    dt = builder.params.frame_period_s
    for index, box in enumerate(movers):
        cells = item["object_id"] == index
        assert cells.any()
        for axis in range(2):
            values = item["flow"][:, axis][cells]
            np.testing.assert_allclose(values.numpy(), -box.velocity[axis] * dt, atol=1e-6)


def test_a_moving_box_keeps_its_mass():
    _, item = car_at_10_mps("measurement")
    moving = item["true_mask"][:, 0] > 0.5
    occupied = (item["masses"][:, 0] * moving).sum(dim=(1, 2))
    assert (moving.sum(dim=(1, 2)) == moving[0].sum()).all()  # 14 x 7 cells in every frame
    np.testing.assert_allclose(occupied.numpy(), 0.95 * float(moving[0].sum()), rtol=1e-6)
    _, filtered = car_at_10_mps("filtered")
    mass = (filtered["masses"][:, 0] * moving).sum(dim=(1, 2))[SceneParams().observed :]
    np.testing.assert_allclose(mass.numpy(), mass[0].item(), rtol=1e-4)  # steady state


def test_the_copy_scores_near_zero_at_one_second(held_out):
    """(a): the constant-velocity ego copy, and an untrained compensated model (which is
    that copy), leave the movers behind."""
    copy = score_forecaster(reference_forecasters()["copy"], held_out)
    assert copy["moving_soft_iou_1s"] < 0.15
    few = held_out_scenes(4)
    small = {"static_stack": [2, 4, 4], "dynamic_stack": [2, 4]}  # any size: its output is 0
    untrained = score_forecaster(synthetic_predictor("double_prong", network_kwargs=small), few)
    copied = score_forecaster(reference_forecasters()["copy"], few)
    for name, value in copied.items():
        assert untrained[name] == pytest.approx(value, abs=1e-6, nan_ok=True), name


def test_a_model_that_copies_its_input_fails_the_threshold(held_out):
    """(b): the learnability threshold can fail."""
    copy = BaselineModule("last_frame", observed=SceneParams().observed)
    assert score_forecaster(copy, held_out)["moving_soft_iou_1s"] < LEARNED_MSIOU_1S


def test_true_velocities_score_high(held_out):
    """(c): boxes moved by their true velocity meet the truth: scene and metric agree."""
    oracle = score_forecaster(reference_forecasters()["oracle"], held_out)
    assert oracle["moving_soft_iou_1s"] > 0.8
    assert oracle["moving_soft_iou"] > 0.8


def test_the_explicit_motion_family_learns_motion_from_scratch():
    """(d): ``double_prong_flow`` at demo size, a few hundred CPU steps from scratch."""
    if "double_prong_flow" not in family_names():
        pytest.skip("the double_prong_flow family is not registered")
    network, _ = demo_settings("double_prong_flow", CONFIG)
    result = train_on_synthetic(
        "double_prong_flow", FLOW_STEPS, network, params=FLOW_SCENES, **FLOW_TRAINING
    )
    assert result.metrics["moving_soft_iou_1s"] >= LEARNED_MSIOU_1S, result.row()
    assert len(result.losses) == FLOW_STEPS
    assert np.mean(result.losses[-20:]) < 0.5 * np.mean(result.losses[:20])


def test_the_learning_rate_schedule_warms_up_then_decays():
    assert lr_factor(0, 100, warmup_steps=10) == pytest.approx(0.1)
    assert lr_factor(9, 100, warmup_steps=10) == pytest.approx(1.0)
    assert lr_factor(50, 100, warmup_steps=10) == 1.0  # constant after the warm-up
    cosine = dict(warmup_steps=10, decay="cosine", final=0.1)
    assert lr_factor(10, 100, **cosine) == pytest.approx(1.0)
    assert lr_factor(99, 100, **cosine) == pytest.approx(0.1)
    # half-way through the decay: the mean of the two ends
    assert lr_factor(10 + 89 / 2, 100, **cosine) == pytest.approx(0.55)
    with pytest.raises(ValueError):
        lr_factor(0, 100, decay="linear")


def test_a_driving_ego_sees_static_structure_move_without_flow():
    builder = SceneBuilder(SceneParams(ego_speed_mps=5.0, masses="measurement"))
    car = MovingBox((-9.0, 6.0), CAR_SIZE_M, 0.0, (10.0, 0.0))
    wall = MovingBox((2.0, -8.0), (6.0, 0.6), 0.0, labelled=False)
    item = builder.scene(0, ([car], [wall]))
    x = torch.from_numpy(builder.spec.cell_centers()[0])
    wall_cells = (item["sgm"] == int(Cell.OCCUPIED)) & (item["true_mask"][:, 0] < 0.5)
    centre_x = torch.stack([x[cells].mean() for cells in wall_cells])
    # the wall drifts back 0.5 m a frame in the vehicle frame, yet it does not move: flow 0
    np.testing.assert_allclose((centre_x[1:] - centre_x[:-1]).numpy(), -0.5, atol=1e-6)
    assert (item["flow"][:, :, wall_cells.any(0)] == 0).all()
    moving = item["true_mask"][:, 0] > 0.5
    np.testing.assert_allclose(item["flow"][:, 0][moving].numpy(), -1.0, atol=1e-6)  # over ground
    assert item["poses"][1, 0, 3] - item["poses"][0, 0, 3] == pytest.approx(0.5)
    exact = builder.fixed_tensors(item, exact=True)
    assert torch.equal(item["fixed_valid"], exact["fixed_valid"])
