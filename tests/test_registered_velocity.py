"""The registered velocity prior: a rigid registration of each object on its earlier masks,
known answers on moving boxes, the aperture problem it solves, and the family's use of it."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pytest
import torch

from dynocc import motion_prior
from dynocc.lit.predictor import PredictorModule
from dynocc.motion_prior import (
    registered_velocity,
    registered_velocity_prior,
    registration_candidates,
    tracker_prior_and_objects,
)

RES = 1.0 / 3.0
SMALL = {"channels": [4, 4, 8, 8], "dilations": [2], "refine_channels": 2}


def _box_frames(v_x: float, v_y: float, frames: int = 5, size: int = 64, shape=(13, 5)):
    """A uniform box (``shape`` cells) moving ``(v_x, v_y)`` cells per frame: ``-v_x`` rows
    and ``-v_y`` columns a frame (the grid convention); ``(frames, size, size)``."""
    occupied = torch.zeros(frames, size, size)
    for t in range(frames):
        back = frames - 1 - t  # frames before the last
        row, col = 25 + int(back * v_x), 30 + int(back * v_y)  # whole cells: integer v
        occupied[t, row : row + shape[0], col : col + shape[1]] = 0.9
    return occupied


def test_the_candidates_are_the_square_lattice_with_the_still_velocity():
    candidates = registration_candidates(4.0, 0.5)
    assert candidates.shape == (17 * 17, 2)
    assert candidates.abs().max() == 4.0
    assert (candidates == 0).all(dim=1).sum() == 1
    with pytest.raises(ValueError, match="must be > 0"):
        registration_candidates(0.0, 0.5)


@pytest.mark.parametrize(
    "v_x, v_y", [(3.0, -1.0), (-2.0, 0.0), (1.0, 2.0), (-4.0, 4.0), (0.0, 0.0)]
)
def test_a_moving_box_registers_at_its_own_velocity_on_every_cell(v_x, v_y):
    occupied = _box_frames(v_x, v_y)
    box = occupied[-1] > 0
    velocity = registered_velocity(occupied, box.long())
    assert velocity.shape == (2, 64, 64) and velocity.dtype == torch.float32
    np.testing.assert_allclose(velocity[0][box].numpy(), v_x)
    np.testing.assert_allclose(velocity[1][box].numpy(), v_y)
    assert (velocity[:, ~box] == 0).all()  # only the last frame's occupied cells


def test_inside_a_uniform_box_a_single_cell_cannot_tell_the_speed_but_the_object_can():
    # The aperture problem: an interior cell's straight path back lies inside the earlier
    # boxes for any speed below the true one, so without the object the slowest tie wins.
    occupied = _box_frames(3.0, -1.0)
    box = occupied[-1] > 0
    alone = registered_velocity(occupied)
    assert (alone[0][box] < 3.0).float().mean() > 0.5
    whole = registered_velocity(occupied, box.long())
    assert (whole[0][box] == 3.0).all()


def test_a_single_cell_object_registers_without_an_object_number():
    # A pedestrian of one cell, 1 row and 1 column a frame: its 3 x 3 neighbourhood is empty
    # in the last frame, so the neighbourhood score is its own.
    occupied = _box_frames(1.0, -1.0, shape=(1, 1))
    velocity = registered_velocity(occupied)
    cell = occupied[-1] > 0
    np.testing.assert_allclose(velocity[:, cell].squeeze().numpy(), [1.0, -1.0])


def test_every_cell_of_an_object_gets_its_velocity_even_one_without_occupied_mass():
    occupied = _box_frames(3.0, -1.0)
    objects = (occupied[-1] > 0).long()
    objects[24, 30:35] = 1  # a marked row in front of the box, free in every frame
    velocity = registered_velocity(occupied, objects)
    np.testing.assert_allclose(velocity[:, objects == 1].T.numpy(), [[3.0, -1.0]] * 70)
    assert (velocity[:, objects == 0] == 0).all()


def test_two_objects_each_get_their_own_velocity():
    first, second = _box_frames(3.0, 0.0, size=96), torch.zeros(5, 96, 96)
    for t in range(5):
        second[t, 70:74, 10 + 2 * t : 14 + 2 * t] = 0.8  # 2 columns a frame: v_y = -2
    occupied = torch.maximum(first, second)
    objects = (first[-1] > 0).long() + 2 * (second[-1] > 0).long()
    velocity = registered_velocity(occupied, objects)
    np.testing.assert_allclose(velocity[:, objects == 1].T.numpy(), [[3.0, 0.0]] * 65)
    np.testing.assert_allclose(velocity[:, objects == 2].T.numpy(), [[0.0, -2.0]] * 16)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match=r"\(k >= 2, H, W\)"):
        registered_velocity(torch.zeros(1, 8, 8))
    with pytest.raises(ValueError, match="objects must be"):
        registered_velocity(_box_frames(1.0, 0.0), torch.ones(8, 8, dtype=torch.long))
    assert (registered_velocity(torch.zeros(3, 8, 8)) == 0).all()  # nothing to move


def _moving_box_batch(size: int = 32, length: int = 8, speed: int = 2):
    """A 4 x 5 box beside a still 3 x 3 post, the box moving ``speed`` columns a frame
    (``v_y = -speed``), a still ego; only the box is masked dynamic."""
    masses = torch.zeros(2, length, 2, size, size)
    masses[:, :, 1] = 0.9
    mask = torch.zeros(2, length, 1, size, size)
    masses[:, :, :, 20:23, 20:23] = torch.tensor([0.95, 0.0]).view(2, 1, 1)
    for t in range(length):
        rows, cols = slice(10, 14), slice(2 + speed * t, 7 + speed * t)
        masses[:, t, :, rows, cols] = torch.tensor([0.95, 0.0]).view(2, 1, 1)
        mask[:, t, 0, rows, cols] = 1.0
    poses = torch.eye(4, dtype=torch.float64).expand(2, length, 4, 4).clone()
    return {"masses": masses, "mask": mask, "true_mask": mask.clone(), "poses": poses}


def test_the_batch_prior_is_the_box_velocity_and_zero_on_the_unmasked_post():
    batch = _moving_box_batch()
    _, objects = tracker_prior_and_objects(batch["masses"], batch["mask"], batch["poses"], 5, RES)
    prior = registered_velocity_prior(batch["masses"], batch["mask"], objects, 5)
    box = batch["mask"][:, 4, 0] > 0.5
    assert prior.shape == (2, 2, 32, 32) and not prior.requires_grad
    np.testing.assert_allclose(prior[:, 0][box].numpy(), 0.0)
    np.testing.assert_allclose(prior[:, 1][box].numpy(), -2.0)
    assert (prior[:, :, 20:23, 20:23] == 0).all()


def test_the_family_feeds_the_registered_prior_when_the_network_names_it():
    batch = _moving_box_batch(speed=3)
    kwargs = {**SMALL, "mask_growth_cells": 0}
    registered = PredictorModule(
        "double_prong_flow",
        {**kwargs, "velocity_prior": "registered"},
        observed=5,
        ego_motion="compensated",
        mode=2,
    )
    with torch.no_grad():
        out = registered.family.prongs(registered, registered.network_batch(batch), 3)
    box = batch["mask"][:, 4, 0] > 0.5
    assert (out["prior"][:, 1][box] == -3.0).all() and (out["prior"][:, 0][box] == 0).all()
    assert (out["velocity"] == 0).all()  # the gate starts at zero: still the copy
    with pytest.raises(ValueError, match="velocity_prior must be one of"):
        PredictorModule(
            "double_prong_flow",
            {**kwargs, "velocity_prior": "optical"},
            observed=5,
            ego_motion="compensated",
            mode=2,
        )


def test_the_trust_target_is_the_best_scale_of_the_prior_on_each_counted_cell():
    from dynocc.lit.families.double_prong_flow import trust_loss

    # Four cells, true velocity (0, -2) cells per frame (backward flow +2/3 m along y) on
    # the first three, still on the fourth; priors: exact, twice, opposite, a ghost motion.
    flow = torch.zeros(1, 2, 1, 5)
    flow[0, 1, 0, :3] = 2.0 * RES
    prior = torch.tensor([[[[0.0, 0.0, 0.0, 0.0, 0.1]], [[-2.0, -4.0, 2.0, -1.0, 0.0]]]])
    labelled = torch.tensor([True])
    # best scales 1, 0.5, 0 (clamped), 0; the fifth cell's prior is under PRIOR_FROM_CELLS
    for trust_value, expected in ((0.0, (1 + 0.25) / 4), (1.0, (0 + 0.25 + 1 + 1) / 4)):
        trust = torch.full((1, 1, 1, 5), trust_value, requires_grad=True)
        loss = trust_loss(trust, prior, flow, labelled, RES)
        assert float(loss.detach()) == pytest.approx(expected)
        loss.backward()
        assert trust.grad[0, 0, 0, 4] == 0  # the uncounted cell has no say
    # unlabelled windows and unknown flow count nowhere, with a graph
    trust = torch.zeros(1, 1, 1, 5, requires_grad=True)
    assert float(trust_loss(trust, prior, flow, torch.tensor([False]), RES).detach()) == 0.0
    nan_flow = torch.full_like(flow, float("nan"))
    loss = trust_loss(trust, prior, nan_flow, labelled, RES)
    assert float(loss.detach()) == 0.0 and loss.requires_grad


def test_a_repeated_window_reads_the_remembered_registration_and_a_caller_cannot_change_it(
    monkeypatch,
):
    batch = _moving_box_batch()
    _, objects = tracker_prior_and_objects(batch["masses"], batch["mask"], batch["poses"], 5, RES)
    calls = []
    original = motion_prior.registered_velocity

    def counted(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(motion_prior, "registered_velocity", counted)
    monkeypatch.setattr(motion_prior, "_registration_memo", OrderedDict())
    first = registered_velocity_prior(batch["masses"], batch["mask"], objects, 5)
    assert len(calls) == 1  # the batch's two windows are equal: the second is a memo hit
    first.fill_(7.0)  # the caller's copy
    again = registered_velocity_prior(batch["masses"], batch["mask"], objects, 5)
    assert len(calls) == 1  # both windows read from the memo
    box = batch["mask"][:, 4, 0] > 0.5
    assert (again[:, 1][box] == -2.0).all() and (again[:, :, ~box[0]] == 0).all()
    moved = batch["mask"].roll(1, dims=-1)  # another window: registered afresh
    other = registered_velocity_prior(
        batch["masses"].roll(1, dims=-1), moved, objects.roll(1, -1), 5
    )
    assert (other[:, 1][moved[:, 4, 0] > 0.5] == -2.0).all()
