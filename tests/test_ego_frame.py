"""Ego motion made explicit: torch warps against the numpy ones, and the compensated
predictors' static-world start."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynocc.baselines import (
    constant_velocity_last_frame,
    constant_velocity_poses,
    ego_compensated_last_frame,
)
from dynocc.grids import GridSpec
from dynocc.grids.raytrace import ego_footprint_mask
from dynocc.grids.warp import relative_se2 as relative_se2_numpy
from dynocc.grids.warp import se2_matrix, warp_classes, warp_masses
from dynocc.lit.ego_frame import (
    ResidualMassHead,
    future_poses,
    reference_coverage,
    reference_footprints,
    relative_se2,
    to_reference_frame,
    valid_masses,
    warp,
)
from dynocc.lit.predictor import PredictorModule

SPEC = GridSpec(size=64)
SMALL_NETWORKS = {
    "double_prong": {"static_stack": [2, 4], "dynamic_stack": [2, 4]},
    "prednet": {"stack_sizes": [2, 4]},
    "predrnnpp": {"num_hidden": [4, 4], "patch_size": 4},
    "mim": {"num_hidden": [4, 4], "patch_size": 4},
}


def _pose(x: float, y: float, yaw: float, z: float = 0.0, pitch: float = 0.0) -> np.ndarray:
    c, s, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    yaw_m = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    pitch_m = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    pose = np.eye(4)
    pose[:3, :3] = yaw_m @ pitch_m
    pose[:3, 3] = [x, y, z]
    return pose


def _masses(rng, shape) -> np.ndarray:
    raw = rng.random((*shape[:-3], 2, *shape[-2:]))
    return (raw / np.maximum(raw.sum(axis=-3, keepdims=True), 1.0) * 0.95).astype(np.float32)


def _window(rng, batch=2, length=8, size=64):
    """Masses and a curving, accelerating drive of each window (world-from-vehicle)."""
    masses = _masses(rng, (batch, length, 2, size, size))
    poses = np.stack(
        [
            np.stack(
                [_pose(1.2 * t + b, 0.15 * t * t, 0.04 * t + 0.01 * t * t) for t in range(length)]
            )
            for b in range(batch)
        ]
    )
    return masses, poses


def test_torch_warp_matches_the_numpy_warps():
    rng = np.random.default_rng(0)
    masses = _masses(rng, (2, 64, 64)).astype(np.float64)
    transforms = (se2_matrix(1.3, -0.7, 0.1), se2_matrix(-4.0, 2.5, -0.6))
    for transform in transforms:
        expected = warp_masses(masses, transform, SPEC)
        got = warp(torch.tensor(masses[None]), torch.tensor(transform[None]), SPEC.resolution_m)
        np.testing.assert_allclose(got[0].numpy(), expected, atol=1e-12)
        for method in ("bilinear", "nearest"):  # the border fill, as grid_sample's padding
            expected = warp_masses(masses, transform, SPEC, method, outside="border")
            for dtype, tolerance in ((torch.float64, 1e-12), (torch.float32, 1e-5)):
                got = warp(
                    torch.tensor(masses[None], dtype=dtype),
                    torch.tensor(transform[None]),
                    SPEC.resolution_m,
                    method,
                    outside="border",
                )
                assert got.dtype == dtype
                np.testing.assert_allclose(got[0].numpy(), expected, atol=tolerance)
    with pytest.raises(ValueError, match="outside must be one of"):
        warp(torch.zeros(1, 2, 8, 8), torch.eye(3)[None].double(), 0.5, outside="mirror")
    for transform in transforms:
        # Nearest cell, for 0/1 masks: the class warp's floor rule (fill 0).
        classes = (rng.random((64, 64)) < 0.3).astype(np.uint8)
        expected = warp_classes(classes, transform, SPEC, fill=0)
        got = warp(
            torch.tensor(classes[None, None], dtype=torch.float32),
            torch.tensor(transform[None]),
            SPEC.resolution_m,
            "nearest",
        )
        np.testing.assert_array_equal(got[0, 0].numpy(), expected)


def test_relative_transforms_and_constant_velocity_poses_match_numpy():
    a, b = _pose(3.0, 4.0, 0.3, z=1.0, pitch=0.02), _pose(5.0, 2.0, 0.5, pitch=-0.01)
    np.testing.assert_allclose(
        relative_se2(torch.tensor(a), torch.tensor(b)).numpy(), relative_se2_numpy(a, b), atol=1e-12
    )
    _, poses = _window(np.random.default_rng(1))
    for observed in (1, 2, 4):
        got = future_poses(torch.tensor(poses), observed, "constant_velocity").numpy()
        np.testing.assert_allclose(got, constant_velocity_poses(poses, observed), atol=1e-9)
        # Only the observed poses are read.
        changed = poses.copy()
        changed[:, observed:] = np.eye(4)
        again = future_poses(torch.tensor(changed), observed, "constant_velocity").numpy()
        np.testing.assert_allclose(again, got, atol=1e-12)
    recorded = future_poses(torch.tensor(poses), 4, "recorded").numpy()
    np.testing.assert_array_equal(recorded, poses)
    with pytest.raises(ValueError, match="future pose source"):
        future_poses(torch.tensor(poses), 4, "planner")


def test_reference_frame_is_the_identity_for_its_own_frame_and_moves_the_others():
    rng = np.random.default_rng(2)
    masses, poses = _window(rng)
    fixed = to_reference_frame(torch.tensor(masses), torch.tensor(poses), 3, SPEC.resolution_m)
    np.testing.assert_allclose(fixed[:, 3].numpy(), masses[:, 3], atol=1e-5)
    transform = relative_se2_numpy(poses[1, 0], poses[1, 3])
    np.testing.assert_allclose(
        fixed[1, 0].numpy(),
        warp_masses(masses[1, 0].astype(np.float64), transform, SPEC),
        atol=1e-5,
    )


def _window_batch(seed: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """A predictor batch of two 8-frame windows (``_window``) with sparse random masks."""
    torch.manual_seed(0)
    rng = np.random.default_rng(seed)
    masses, poses = _window(rng)
    batch = {
        "masses": torch.tensor(masses),
        "mask": torch.tensor((rng.random((2, 8, 1, 64, 64)) < 0.05).astype(np.float32)),
        "true_mask": torch.zeros(2, 8, 1, 64, 64),
        "poses": torch.tensor(poses),
    }
    return masses, poses, batch


@pytest.mark.parametrize("family", sorted(SMALL_NETWORKS))
def test_untrained_compensated_model_is_the_static_world_baseline(family):
    """The zero-initialised residual head: an untrained compensated model of every family
    predicts the last observed grid moved by the future ego motion, exactly the
    constant-velocity baseline (default poses) or the recorded-motion one."""
    masses, poses, batch = _window_batch(seed=3)
    module = PredictorModule(
        family, SMALL_NETWORKS[family], observed=4, ego_motion="compensated"
    ).eval()
    ego = ego_footprint_mask(SPEC)
    with torch.no_grad():
        planned_free = module.predict_future(batch).numpy()
        module.future_pose_source = "recorded"
        planned = module.predict_future(batch).numpy()
    np.testing.assert_allclose(
        planned_free, constant_velocity_last_frame(masses, poses, 4, ego_mask=ego), atol=1e-5
    )
    np.testing.assert_allclose(
        planned, ego_compensated_last_frame(masses, poses, 4, ego_mask=ego), atol=1e-5
    )
    assert np.abs(planned - planned_free).max() > 0.1, "the two pose sources differ here"
    # With the border fill: the border baselines under both pose sources.
    border = PredictorModule(
        family, SMALL_NETWORKS[family], observed=4, ego_motion="compensated", outside_fill="border"
    ).eval()
    with torch.no_grad():
        extended = border.predict_future(batch).numpy()
        border.future_pose_source = "recorded"
        extended_planned = border.predict_future(batch).numpy()
    np.testing.assert_allclose(
        extended,
        constant_velocity_last_frame(masses, poses, 4, ego_mask=ego, outside="border"),
        atol=1e-5,
    )
    np.testing.assert_allclose(
        extended_planned,
        ego_compensated_last_frame(masses, poses, 4, ego_mask=ego, outside="border"),
        atol=1e-5,
    )
    # Where the last grid reaches, the fills agree; where it does not, the border's cells
    # hold mass (the random masses are nowhere vacuous) and the vacuous fill holds none.
    cv = constant_velocity_poses(poses, 4)
    for b in range(len(masses)):
        for j, t in enumerate(range(4, masses.shape[1])):
            marker = np.stack([np.ones(SPEC.shape), np.zeros(SPEC.shape)])
            reach = warp_masses(marker, relative_se2_numpy(cv[b, 3], cv[b, t]), SPEC)[0]
            inside, outside = reach > 1 - 1e-9, reach == 0
            assert outside.any() and inside.any()
            np.testing.assert_allclose(
                extended[b, j][:, inside], planned_free[b, j][:, inside], atol=1e-5
            )
            assert (planned_free[b, j][:, outside] == 0).all()
            assert (extended[b, j][:, outside].sum(axis=0) > 0).all()
    # The implicit model of the same family is not the static world.
    implicit = PredictorModule(family, SMALL_NETWORKS[family], observed=4).eval()
    with torch.no_grad():
        assert np.abs(implicit.predict_future(batch).numpy() - planned_free).max() > 0.05


@pytest.mark.parametrize("family", sorted(SMALL_NETWORKS))
def test_untrained_implicit_residual_model_is_the_last_frame_and_direct_is_not(family):
    """``output="residual"`` with the paper's implicit ego motion: an untrained model of
    every family repeats the last observed grid in its own frame (the ``last_frame``
    baseline), without reading a pose; ``output="direct"`` (the paper's) does not."""
    masses, _, batch = _window_batch(seed=5)
    batch["poses"] = torch.full_like(batch["poses"], float("nan"))  # never read
    residual = PredictorModule(family, SMALL_NETWORKS[family], observed=4, output="residual")
    direct = PredictorModule(family, SMALL_NETWORKS[family], observed=4, output="direct")
    assert residual.residual and not residual.compensated and not direct.residual
    with torch.no_grad():
        got = residual.eval().predict_future(batch).numpy()
        paper = direct.eval().predict_future(batch).numpy()
    last = np.repeat(masses[:, 3:4], 4, axis=1)
    np.testing.assert_allclose(got, last, atol=1e-6)
    assert np.abs(paper - last).max() > 0.05
    with pytest.raises(ValueError, match="output must be one of"):
        PredictorModule(family, SMALL_NETWORKS[family], observed=4, output="skip")


def test_residual_head_learns_and_keeps_masses_valid():
    torch.manual_seed(0)
    head = ResidualMassHead()
    rng = np.random.default_rng(4)
    raw = torch.tensor(_masses(rng, (2, 3, 2, 16, 16)), requires_grad=True)
    base = torch.tensor(_masses(rng, (2, 3, 2, 16, 16)))
    out = head(raw, base)
    torch.testing.assert_close(out, base)  # zero-initialised: the static world
    target = torch.tensor(_masses(rng, (2, 3, 2, 16, 16)))
    optimiser = torch.optim.Adam(head.parameters(), lr=0.05)
    first = None
    for _ in range(30):
        loss = (head(raw, base) - target).abs().mean()
        first = first if first is not None else loss.item()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert loss.item() < first - 0.01
    assert raw.grad is not None and raw.grad.abs().sum() > 0, "gradients reach the network"
    out = head(raw, base).detach()
    assert out.min() >= 0 and out.sum(dim=2).max() <= 1 + 1e-6
    wild = valid_masses(torch.tensor([[[[1.5]], [[0.9]]], [[[-0.2]], [[0.4]]]]))
    assert wild.min() >= 0 and wild.sum(dim=1).max() <= 1 + 1e-6


def test_occupied_target_cells_weigh_more_in_the_losses():
    from dynocc.lit.families import target_weighted_mean

    target = torch.zeros(1, 1, 2, 1, 4)
    target[0, 0, 0, 0, 0] = 1.0  # one occupied cell (p = 1), three vacuous (p = 0.5)
    error = torch.ones_like(target)
    error[..., 0] = 3.0  # the error on the occupied cell
    assert target_weighted_mean(error, target, 1.0).item() == pytest.approx(6 / 4)
    # Weight 5 on the occupied cell: (5 * 3 + 3 * 1) / (5 + 3) per channel.
    assert target_weighted_mean(error, target, 5.0).item() == pytest.approx(18 / 8)


def test_a_checkpoint_from_before_the_fill_option_keeps_the_vacuous_fill(tmp_path):
    """Checkpoints written before ``outside_fill``, ``loss_cells`` and ``footprint``
    existed carry no such keys: they load with the behaviour they were trained and
    evaluated with (vacuous fill and footprint, every loss cell); a bad value is refused."""
    from dynocc.lit.checkpoints import module_from_checkpoint

    masses, poses, batch = _window_batch(seed=5)
    module = PredictorModule(
        "prednet", SMALL_NETWORKS["prednet"], observed=4, ego_motion="compensated"
    )
    newer = ("outside_fill", "loss_cells", "footprint", "vacated_masses")
    hyper_parameters = {k: v for k, v in dict(module.hparams).items() if k not in newer}
    torch.save(
        {"state_dict": module.state_dict(), "hyper_parameters": hyper_parameters},
        tmp_path / "old.ckpt",
    )
    old = module_from_checkpoint(PredictorModule, tmp_path / "old.ckpt")
    assert old.hparams.outside_fill == "vacuous"
    assert (old.hparams.loss_cells, old.hparams.footprint) == ("all", "vacuous")
    assert old.hparams.vacated_masses is None and not old.learned_footprint
    with torch.no_grad():
        predicted = old.predict_future(batch).numpy()
    ego = ego_footprint_mask(SPEC)
    np.testing.assert_allclose(
        predicted, constant_velocity_last_frame(masses, poses, 4, ego_mask=ego), atol=1e-5
    )
    with pytest.raises(ValueError, match="outside_fill must be one of"):
        PredictorModule("prednet", SMALL_NETWORKS["prednet"], outside_fill="mirror")


def test_each_trivial_forecaster_kind_is_its_baseline_function():
    """``BaselineModule`` dispatches every kind, the ``_border`` suffix included, to the
    numpy baseline with the matching poses and fill (ego footprint kept in place)."""
    from dynocc.lit.evaluation import BaselineModule

    masses, poses, batch = _window_batch(seed=6)
    ego = ego_footprint_mask(SPEC)
    expected = {
        "constant_velocity_last_frame": constant_velocity_last_frame(
            masses, poses, 4, ego_mask=ego
        ),
        "ego_compensated_last_frame": ego_compensated_last_frame(masses, poses, 4, ego_mask=ego),
        "constant_velocity_last_frame_border": constant_velocity_last_frame(
            masses, poses, 4, ego_mask=ego, outside="border"
        ),
        "ego_compensated_last_frame_border": ego_compensated_last_frame(
            masses, poses, 4, ego_mask=ego, outside="border"
        ),
        "constant_velocity_last_frame_border_vacated": constant_velocity_last_frame(
            masses, poses, 4, ego_mask=ego, outside="border", vacated=(0.0, 1.0)
        ),
        "ego_compensated_last_frame_border_vacated": ego_compensated_last_frame(
            masses, poses, 4, ego_mask=ego, outside="border", vacated=(0.0, 1.0)
        ),
    }
    outputs = {}
    for kind, want in expected.items():
        vacated = (0.0, 1.0) if kind.endswith("_vacated") else None
        module = BaselineModule(
            kind, observed=4, resolution_m=SPEC.resolution_m, vacated_masses=vacated
        )
        outputs[kind] = module.predict_future(batch).numpy()
        np.testing.assert_allclose(outputs[kind], want, atol=1e-6)
    # the six really differ: the fills and the pose sources all matter here
    values = list(outputs.values())
    assert all(np.abs(a - b).max() > 1e-3 for i, a in enumerate(values) for b in values[i + 1 :])
    with pytest.raises(ValueError, match="vacated_masses are needed"):
        BaselineModule("constant_velocity_last_frame_border_vacated")
    with pytest.raises(ValueError, match="vacated_masses are needed"):
        BaselineModule("constant_velocity_last_frame_border", vacated_masses=(0.0, 1.0))
    with pytest.raises(ValueError, match="summing to <= 1"):
        BaselineModule("constant_velocity_last_frame_border_vacated", vacated_masses=(0.5, 0.6))


def test_reference_coverage_is_where_a_frame_reaches_into_the_fixed_frame():
    """A frame 3 m behind the reference (driving straight along x) covers every cell of the
    reference grid but its front 9 rows; the reference covers itself; a rotated frame covers
    what the numpy warp of an all-ones marker reaches."""
    resolution = SPEC.resolution_m
    poses = np.stack([_pose(-3.0, 0.0, 0.0), _pose(0.0, 0.0, 0.0), _pose(1.0, -2.0, 0.6)])
    covered = reference_coverage(torch.tensor(poses)[None], 1, SPEC.size, resolution)
    assert covered.shape == (1, 3, 1, SPEC.size, SPEC.size) and covered.dtype == torch.bool
    assert covered[0, 1].all()
    behind = covered[0, 0, 0].numpy()
    shift = round(3.0 / resolution)  # rows run from +x (row 0) to -x
    assert not behind[:shift].any() and behind[shift:].all()
    marker = np.stack([np.ones(SPEC.shape), np.zeros(SPEC.shape)])
    reach = warp_masses(marker, relative_se2_numpy(poses[2], poses[1]), SPEC)[0]
    np.testing.assert_array_equal(covered[0, 2, 0].numpy(), reach > 1 - 1e-9)


def test_covered_loss_cells_leave_out_what_a_target_frame_never_saw():
    """``loss_cells="covered"``: the fixed-frame loss counts only cells each target frame
    covers, so an error in the uncovered cells costs nothing, one in covered cells does; the
    dataset's ``fixed_valid`` and the module's own warp agree; ``"all"`` counts every cell."""
    _, _, batch = _window_batch(seed=5)
    covered = PredictorModule(
        "prednet",
        SMALL_NETWORKS["prednet"],
        mode=2,
        observed=4,
        ego_motion="compensated",
        loss_cells="covered",
    )
    everywhere = PredictorModule(
        "prednet",
        SMALL_NETWORKS["prednet"],
        mode=2,
        observed=4,
        ego_motion="compensated",
        loss_cells="all",
    )
    assert "valid" not in covered.network_batch(batch), "only the losses read it"
    fixed = covered.network_batch(batch, for_loss=True)
    valid = fixed["valid"]
    ego = torch.from_numpy(ego_footprint_mask(SPEC))
    expected = reference_coverage(batch["poses"], 3, 64, covered.hparams.resolution_m, ego)
    assert torch.equal(valid, expected) and (~valid).any() and valid.any()
    assert not valid[:, 3, 0][:, ego].any(), "the reference frame's own footprint is out"
    inside = reference_coverage(batch["poses"], 3, 64, covered.hparams.resolution_m)
    assert torch.equal(valid, inside & ~reference_footprints(batch["poses"], 3, ego, 1 / 3))
    assert "valid" not in everywhere.network_batch(batch, for_loss=True)
    target = fixed["masses"][:, 1:]
    family = covered.family
    off_target = target + 0.3 * (~fixed["valid"][:, 1:]).float()
    assert family.error(off_target, target, "abs", valid[:, 1:]).item() == 0.0
    assert family.error(off_target, target, "abs").item() > 0.0
    on_target = target + 0.3 * fixed["valid"][:, 1:].float()
    assert family.error(on_target, target, "abs", valid[:, 1:]).item() == pytest.approx(0.3)
    with pytest.raises(ValueError, match="loss_cells"):
        PredictorModule("prednet", SMALL_NETWORKS["prednet"], loss_cells="some")


def test_covered_layer0_errors_are_the_networks_own_over_every_cell():
    """Mode 1's layer-0 errors over the covered cells: over all cells they are PredNet's own
    ``errors[..., 0]``; a prediction error only outside the covered cells costs nothing."""
    from dynocc.lit.families.prednet import layer0_errors
    from dynocc.models.prednet import PredNet

    torch.manual_seed(0)
    frames = torch.rand(2, 5, 2, 16, 16) * 0.5
    out = PredNet(stack_sizes=[2, 4]).eval()(frames)
    everywhere = torch.ones(2, 5, 1, 16, 16, dtype=torch.bool)
    np.testing.assert_allclose(
        layer0_errors(out["predictions"], frames, everywhere).detach().numpy(),
        out["errors"][..., :1].detach().numpy(),
        rtol=1e-5,
        atol=1e-7,
    )
    assert layer0_errors(out["predictions"], frames, None) is None
    valid = torch.zeros_like(everywhere)
    valid[..., :8, :] = True
    shifted = frames.clone()
    shifted[..., 8:, :] += 0.4
    np.testing.assert_allclose(
        layer0_errors(out["predictions"], shifted, valid).detach().numpy(),
        layer0_errors(out["predictions"], frames, valid).detach().numpy(),
    )


def test_reference_footprints_follow_the_ego_through_the_fixed_frame():
    """The ego footprint of a frame 3 m behind the reference lies 9 rows behind the
    reference's own footprint (rows run from +x to -x); the reference's is the mask."""
    ego = torch.from_numpy(ego_footprint_mask(SPEC))
    poses = torch.tensor(np.stack([_pose(-3.0, 0.0, 0.0), _pose(0.0, 0.0, 0.0)]))[None]
    footprints = reference_footprints(poses, 1, ego, SPEC.resolution_m)
    assert torch.equal(footprints[0, 1, 0], ego)
    assert torch.equal(footprints[0, 0, 0], torch.roll(ego, 9, dims=0))


def test_a_learned_footprint_starts_as_the_baseline_and_can_free_the_cells_the_ego_leaves():
    """``footprint="learned"``: untrained (``vacated_masses`` None), the model is still the
    static-world baseline (its residual base is vacuous on the footprint, what the baseline
    forces); the prediction on the footprint moves out with the rest, so free starting
    masses there free the trail behind the ego, which the vacuous rule keeps unknown."""
    masses, poses, batch = _window_batch(seed=7)
    ego = ego_footprint_mask(SPEC)
    learned = PredictorModule(
        "prednet",
        SMALL_NETWORKS["prednet"],
        observed=4,
        ego_motion="compensated",
        outside_fill="border",
        footprint="learned",
    ).eval()
    with torch.no_grad():
        start = learned.predict_future(batch).numpy()
    np.testing.assert_allclose(
        start,
        constant_velocity_last_frame(masses, poses, 4, ego_mask=ego, outside="border"),
        atol=1e-5,
    )
    # Starting from free masses on the cells the ego leaves, the zero head keeps them.
    learned.hparams["vacated_masses"] = (0.0, 0.99)
    with torch.no_grad():
        freed = learned.predict_future(batch).numpy()
    # ... which is the *_border_vacated baseline with the same masses: where it starts
    np.testing.assert_allclose(
        freed,
        constant_velocity_last_frame(
            masses, poses, 4, ego_mask=ego, outside="border", vacated=(0.0, 0.99)
        ),
        atol=1e-5,
    )
    cv = constant_velocity_poses(poses, 4)
    marker = np.stack([ego.astype(np.float64), np.zeros(SPEC.shape)])
    for b in range(len(masses)):
        trail = warp_masses(marker, relative_se2_numpy(cv[b, 3], cv[b, -1]), SPEC)[0] > 0.999
        trail &= ~ego
        assert trail.sum() > 10
        np.testing.assert_allclose(freed[b, -1][1][trail], 0.99, atol=1e-5)
        assert (freed[b, -1][0][trail] == 0).all() and (start[b, -1][1][trail] == 0).all()
        np.testing.assert_allclose(freed[b, -1][:, ego], masses[b, 3][:, ego], atol=1e-6)
    with pytest.raises(ValueError, match="footprint"):
        PredictorModule("prednet", SMALL_NETWORKS["prednet"], footprint="some")


@pytest.mark.parametrize("family", ["double_prong", "predrnnpp"])
def test_mode2_losses_ignore_targets_a_frame_never_covered(family):
    """Mode 2 of the double prong (fused and dynamic terms) and of an RNN baseline under
    ``loss_cells="covered"``: changing the future targets where the fixed frame is not
    covered leaves the loss as it is; under ``"all"`` it moves it."""
    _, _, batch = _window_batch(seed=9)
    batch["true_mask"] = batch["mask"].clone()
    losses = {}
    for cells in ("covered", "all"):
        torch.manual_seed(0)
        module = PredictorModule(
            family,
            SMALL_NETWORKS[family],
            mode=2,
            observed=4,
            ego_motion="compensated",
            loss_cells=cells,
        ).eval()
        fixed = module.network_batch(batch, for_loss=True)
        covered = reference_coverage(
            batch["poses"], 3, 64, 1 / 3, torch.from_numpy(ego_footprint_mask(SPEC))
        )
        assert (~covered[:, 4:]).any()
        changed = fixed["masses"].clone()
        future = torch.zeros_like(covered)
        future[:, 4:] = True
        outside = (future & ~covered).expand_as(changed)
        changed[outside] = 0.5 * (1.0 - changed[outside])  # other valid masses
        variant = {f"fixed_{key}": fixed[key] for key in ("mask", "true_mask")}
        variant["fixed_masses"] = changed
        variant["fixed_valid"] = covered
        with torch.no_grad():
            base, _ = module.compute_loss(batch)
            moved, _ = module.compute_loss({**batch, **variant})
        losses[cells] = (base.item(), moved.item())
    assert losses["covered"][0] == pytest.approx(losses["covered"][1], rel=1e-6)
    assert abs(losses["all"][0] - losses["all"][1]) > 1e-4


@pytest.mark.parametrize("family", ["double_prong", "prednet"])
def test_an_untrained_learned_footprint_model_is_the_vacated_baseline(family):
    """With the estimated ``vacated_masses``, an untrained compensated model (border fill,
    learned footprint) is the ``*_border_vacated`` baseline under both pose sources: the
    constant it starts from is a table row of its own."""
    from dynocc.lit.evaluation import BaselineModule

    masses, poses, batch = _window_batch(seed=11)
    vacated = (0.02, 0.9)
    module = PredictorModule(
        family,
        SMALL_NETWORKS[family],
        observed=4,
        ego_motion="compensated",
        outside_fill="border",
        footprint="learned",
        vacated_masses=vacated,
    ).eval()
    for source, kind in (
        ("constant_velocity", "constant_velocity_last_frame_border_vacated"),
        ("recorded", "ego_compensated_last_frame_border_vacated"),
    ):
        module.future_pose_source = source
        baseline = BaselineModule(
            kind, observed=4, resolution_m=SPEC.resolution_m, vacated_masses=vacated
        )
        with torch.no_grad():
            got = module.predict_future(batch).numpy()
        np.testing.assert_allclose(got, baseline.predict_future(batch).numpy(), atol=1e-5)


def test_evaluate_warns_when_a_model_started_from_another_vacated_constant(caplog):
    from dynocc.stages.evaluate import check_vacated_start

    def model(**settings):
        return PredictorModule("prednet", SMALL_NETWORKS["prednet"], observed=4, **settings)

    learned = {"ego_motion": "compensated", "footprint": "learned"}
    assert check_vacated_start("a", model(**learned, vacated_masses=(0.01, 0.9)), (0.01, 0.9))
    assert check_vacated_start("implicit", model(), (0.01, 0.9))
    assert check_vacated_start("old", model(ego_motion="compensated"), (0.01, 0.9))
    with caplog.at_level("WARNING"):
        assert not check_vacated_start(
            "b", model(**learned, vacated_masses=(0.0, 0.5)), (0.01, 0.9)
        )
    assert "b started its vacated footprint from (0.0, 0.5)" in caplog.text
