"""The double prong with explicit motion: the splat, the untrained identity, the flow loss,
gradients through the move, a few training steps, and its per-family training settings."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from dynocc.baselines import constant_velocity_last_frame
from dynocc.config import validate_config
from dynocc.grids import GridSpec
from dynocc.grids.raytrace import ego_footprint_mask
from dynocc.lit.evaluation import BaselineModule
from dynocc.lit.families.double_prong_flow import flow_loss
from dynocc.lit.predictor import PredictorModule
from dynocc.models.double_prong_flow import object_mean, splat_forward
from dynocc.motion_prior import tracker_prior_and_objects, tracker_velocity_prior

SMALL = {"channels": [4, 4, 8, 8], "dilations": [2], "refine_channels": 2}
RES = 1.0 / 3.0


def _random_window(seed: int, size: int = 64, length: int = 8):
    """Random valid masses and a turning, driving ego (as tests/test_ego_frame.py)."""
    from dynocc.grids.warp import se2_matrix

    rng = np.random.default_rng(seed)
    m_o = rng.random((2, length, size, size)).astype(np.float32)
    m_f = ((1.0 - m_o) * rng.random((2, length, size, size))).astype(np.float32)
    masses = np.stack([m_o, m_f], axis=2)
    poses = np.zeros((2, length, 4, 4))
    for b in range(2):
        for t in range(length):
            planar = se2_matrix(1.1 * t + b, 0.3 * t, 0.04 * t * (1 + b))
            poses[b, t] = np.eye(4)
            poses[b, t, :2, :2], poses[b, t, :2, 3] = planar[:2, :2], planar[:2, 2]
    mask = (rng.random((2, length, 1, size, size)) < 0.05).astype(np.float32)
    batch = {
        "masses": torch.tensor(masses),
        "mask": torch.tensor(mask),
        "true_mask": torch.tensor(mask),
        "poses": torch.tensor(poses),
    }
    return masses, poses, batch


def _moving_box_batch(batch: int = 2, size: int = 32, length: int = 8, speed: int = 2):
    """A 4 x 5 occupied box on free ground moving ``speed`` columns per frame (vehicle
    ``-y``), a still ego: the true backward flow is ``(0, +speed * RES)`` metres."""
    masses = torch.zeros(batch, length, 2, size, size)
    masses[:, :, 1] = 0.9
    mask = torch.zeros(batch, length, 1, size, size)
    flow = torch.zeros(batch, length, 2, size, size)
    for t in range(length):
        rows, cols = slice(10, 14), slice(2 + speed * t, 7 + speed * t)
        masses[:, t, :, rows, cols] = torch.tensor([0.95, 0.0]).view(2, 1, 1)
        mask[:, t, 0, rows, cols] = 1.0
        flow[:, t, 1, rows, cols] = speed * RES
    return {
        "masses": masses,
        "mask": mask,
        "true_mask": mask.clone(),
        "poses": torch.eye(4, dtype=torch.float64).expand(batch, length, 4, 4).clone(),
        "flow": flow,
        "motion_labels": torch.ones(batch, dtype=torch.bool),
    }


def test_splat_moves_a_box_by_an_integer_velocity_exactly_and_conserves_it():
    layer = torch.zeros(1, 2, 16, 16)
    layer[0, 0, 3:6, 4:8] = torch.arange(12.0).view(3, 4) / 12 + 0.1
    layer[0, 1, 3:6, 4:8] = 0.05
    shift = torch.zeros(1, 2, 16, 16)
    shift[:, 0], shift[:, 1] = 5.0, -2.0
    moved = splat_forward(layer, shift)
    expected = torch.zeros_like(layer)
    expected[0, :, 8:11, 2:6] = layer[0, :, 3:6, 4:8]
    assert torch.equal(moved, expected)
    assert torch.equal(moved.sum(dim=(2, 3)), layer.sum(dim=(2, 3)))
    assert (moved[0, :, 3:6, 6:8] == 0).all(), "the old cells are left empty"
    # Mass moved beyond the grid is dropped.
    shift[:, 0] = 13.0
    assert splat_forward(layer, shift).sum() == 0


def test_a_half_cell_velocity_splits_the_mass_bilinearly():
    layer = torch.zeros(1, 1, 8, 8)
    layer[0, 0, 2, 3] = 1.0
    shift = torch.zeros(1, 2, 8, 8)
    shift[:, 0] = 0.5
    moved = splat_forward(layer, shift)[0, 0]
    assert moved[2, 3] == 0.5 and moved[3, 3] == 0.5 and moved.sum() == 1.0
    shift[:, 1] = -0.5
    moved = splat_forward(layer, shift)[0, 0]
    np.testing.assert_array_equal(moved[2:4, 2:4].numpy(), np.full((2, 2), 0.25))
    assert moved.sum() == 1.0


@pytest.mark.parametrize("mask_source", ["gt", "none"])
def test_the_untrained_model_is_the_constant_velocity_ego_copy(mask_source):
    masses, poses, batch = _random_window(seed=4)
    spec = GridSpec(size=64)
    module = PredictorModule(
        "double_prong_flow", SMALL, observed=4, ego_motion="compensated", mask_source=mask_source
    ).eval()
    copy = PredictorModule("prednet", {"stack_sizes": [2, 4]}, observed=4, ego_motion="compensated")
    with torch.no_grad():
        _, fixed, _ = module.forecast(batch, in_own_frames=False)
        got = module.predict_future(batch).numpy()
        copied = copy.eval().predict_future(batch).numpy()
    # In the fixed frame, the last observed grid bit for bit; in the future frames, the
    # same warps as every other untrained compensated family's, and the numpy baseline to
    # the float32 warp's precision.
    last = module.network_batch(batch)["masses"][:, 3:4].expand_as(fixed)
    assert torch.equal(fixed, last)
    np.testing.assert_array_equal(got, copied)
    expected = constant_velocity_last_frame(masses, poses, 4, ego_mask=ego_footprint_mask(spec))
    np.testing.assert_allclose(got, expected, atol=1e-5)
    # Border fill and learned footprint: the *_border_vacated baseline.
    vacated = (0.02, 0.9)
    module = PredictorModule(
        "double_prong_flow",
        SMALL,
        observed=4,
        ego_motion="compensated",
        mask_source=mask_source,
        outside_fill="border",
        footprint="learned",
        vacated_masses=vacated,
    ).eval()
    baseline = BaselineModule(
        "constant_velocity_last_frame_border_vacated",
        observed=4,
        resolution_m=spec.resolution_m,
        vacated_masses=vacated,
    )
    with torch.no_grad():
        got = module.predict_future(batch).numpy()
        np.testing.assert_allclose(got, baseline.predict_future(batch).numpy(), atol=1e-5)


def test_the_flow_loss_is_zero_at_the_true_velocity_and_positive_otherwise():
    batch = _moving_box_batch()
    flow = batch["flow"][:, 4]
    truth = -flow / RES  # (0, -2) cells per frame on the box
    labelled = torch.ones(2, dtype=torch.bool)
    layer = batch["mask"][:, 4]
    assert flow_loss(truth, flow, labelled, layer, RES) == 0
    assert flow_loss(torch.zeros_like(truth), flow, labelled, layer, RES) > 0.5
    assert flow_loss(truth + 0.1, flow, labelled, layer, RES) > 0
    # Unlabelled windows and unknown (NaN) flow count nothing.
    assert flow_loss(torch.zeros_like(truth), flow, ~labelled, layer, RES) == 0
    unknown = torch.full_like(flow, float("nan"))
    assert flow_loss(torch.zeros_like(truth), unknown, labelled, layer, RES) == 0


def test_gradients_reach_the_velocity_head_through_the_splat():
    batch = _moving_box_batch()
    del batch["flow"]  # the occupancy loss alone, through the move
    module = PredictorModule(
        "double_prong_flow", SMALL, observed=5, ego_motion="compensated", mode=2
    )
    loss, parts = module.compute_loss(batch, training=True)
    assert set(parts) == {"occupancy"}
    loss.backward()
    assert module.model.velocity_head.weight.grad.abs().sum() > 0
    assert module.model.velocity_head.bias.grad.abs().sum() > 0


def test_a_flow_only_loss_computes_the_velocity_alone_and_gives_the_same_flow_term():
    torch.manual_seed(1)
    batch = _moving_box_batch()
    losses, grads = {}, {}
    for weight in (0.0, 0.5):
        torch.manual_seed(1)
        module = PredictorModule(
            "double_prong_flow", SMALL, observed=5, ego_motion="compensated", full_weight=weight
        )
        torch.nn.init.normal_(module.model.velocity_head.weight, std=0.1)  # a non-zero velocity
        loss, parts = module.compute_loss(batch, training=True)
        losses[weight] = parts
        module.model.zero_grad()
        parts["flow"].backward()
        grads[weight] = module.model.stem[0].weight.grad.clone()
    assert set(losses[0.0]) == {"flow", "trust"}
    assert set(losses[0.5]) == {"flow", "trust", "occupancy"}
    assert torch.equal(losses[0.0]["flow"], losses[0.5]["flow"])
    assert torch.equal(losses[0.0]["trust"], losses[0.5]["trust"])
    assert torch.allclose(grads[0.0], grads[0.5]) and grads[0.0].abs().sum() > 0


def test_the_family_learns_a_velocity_in_a_few_steps():
    torch.manual_seed(0)
    batch = _moving_box_batch()
    module = PredictorModule(
        "double_prong_flow", SMALL, observed=5, ego_motion="compensated", full_weight=0.0
    )
    optimiser = torch.optim.Adam(module.parameters(), lr=5e-3)
    losses = []
    for _ in range(40):
        optimiser.zero_grad()
        loss, _ = module.compute_loss(batch, training=True)
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.3 * losses[0]
    module.eval()
    with torch.no_grad():
        out = module.family.prongs(module, module.network_batch(batch), 3)
    v_y = out["velocity"][:, 1, 10:14, 10:15]  # the box at the last observed frame
    assert (v_y < -1.0).float().mean() > 0.8, v_y.mean()
    # The moved box lies ahead of the copy: more occupied mass where it will be.
    assert out["fused"][:, 2, 0, 10:14, 16:21].mean() > 0.3


def test_the_tracker_prior_is_the_box_velocity_on_its_last_observed_cells():
    batch = _moving_box_batch(speed=2)  # 2 columns a frame: v_y = -2 cells per frame
    prior = tracker_velocity_prior(batch["masses"], batch["mask"], batch["poses"], 5, RES)
    box = batch["mask"][:, 4, 0] > 0.5  # rows 10-13, columns 10-14
    assert prior.shape == (2, 2, 32, 32) and not prior.requires_grad
    np.testing.assert_allclose(prior[:, 0][box].numpy(), 0.0, atol=1e-5)
    np.testing.assert_allclose(prior[:, 1][box].numpy(), -2.0, atol=1e-5)
    assert (prior[:, :, ~box[0]] == 0).all()
    # A driving ego (+0.5 m a frame along x): the tracker removes the ego motion through the
    # poses, in each frame's own vehicle frame the box also drifts back 1.5 cells a frame.
    driving = batch["poses"].clone()
    driving[:, :, 0, 3] = 0.5 * torch.arange(8, dtype=torch.float64)
    masses = torch.zeros_like(batch["masses"])
    mask = torch.zeros_like(batch["mask"])
    for t in range(8):
        rows, cols = slice(4 + (3 * t) // 2, 8 + (3 * t) // 2), slice(2 + 2 * t, 7 + 2 * t)
        mask[:, t, 0, rows, cols] = 1.0
    masses[:, :, :1] = 0.95 * mask
    prior = tracker_velocity_prior(masses, mask, driving, 4, RES)
    box = mask[:, 3, 0] > 0.5
    # x: -0.5 m per frame in the own frame's cells (the integer rows: 1.5 on average, fitted
    # over rows 4, 5, 7, 8: slope 1.4 cells) plus the ego's 1.5 cells -> 0.1 cells per frame
    np.testing.assert_allclose(prior[:, 0][box].numpy(), 1.5 - 1.4, atol=1e-5)
    np.testing.assert_allclose(prior[:, 1][box].numpy(), -2.0, atol=1e-5)


def test_the_prior_enters_the_velocity_through_a_gate_that_starts_at_zero_and_learns():
    batch = _moving_box_batch(speed=2)
    module = PredictorModule(
        "double_prong_flow", SMALL, observed=5, ego_motion="compensated", mode=2
    )
    with torch.no_grad():
        out = module.family.prongs(module, module.network_batch(batch), 3)
    box = batch["mask"][:, 4, 0] > 0.5
    assert (out["prior"][:, 1][box] == -2.0).all()
    assert (out["velocity"] == 0).all()  # g = 0, head 0: the copy
    loss, _ = module.compute_loss(batch, training=True)
    loss.backward()
    assert module.model.prior_gate.bias.grad.abs() > 0
    assert module.model.prior_gate.weight.grad.abs().sum() > 0
    # Full trust (g = 1): the velocity is the prior and the box lands where it will be.
    with torch.no_grad():
        module.model.prior_gate.bias.fill_(1.0)
        out = module.family.prongs(module, module.network_batch(batch), 3)
    assert torch.equal(out["velocity"], out["prior"])
    expected = batch["mask"][:, 7, 0] * 0.95  # the box 3 frames on
    torch.testing.assert_close(out["moved"][:, 2, 0], expected)


def _composed(overrides=()):
    from dynocc.config.compose import compose_conf

    return validate_config(compose_conf(list(overrides)))


def test_per_family_training_overrides_change_the_paper_families_precision_only():
    from dynocc.stages.train_predictor import predictor_datamodule, with_family_training

    cfg = _composed()
    for family in ("double_prong", "prednet", "predrnnpp", "mim"):
        cfg_family = _composed([f"predictor.family={family}"])
        resolved = OmegaConf.to_container(with_family_training(cfg_family), resolve=True)
        shared = OmegaConf.to_container(cfg_family, resolve=True)
        del shared["predictor"]["training"]
        assert shared["trainer"]["precision"] == "32-true"
        shared["trainer"]["precision"] = "bf16-mixed"
        assert resolved == shared, family
        datamodule = predictor_datamodule(with_family_training(cfg_family), "gt", None)
        assert not datamodule.motion
    flow_cfg = with_family_training(_composed(["predictor.family=double_prong_flow"]))
    own = cfg.predictor.training.double_prong_flow
    assert flow_cfg.predictor.train_crop_cells is None
    assert flow_cfg.trainer.precision == own.precision
    assert flow_cfg.predictor.mode1.lr == own.mode1.lr
    assert flow_cfg.predictor.batch_size == cfg.predictor.batch_size  # not overridden
    assert "training" not in flow_cfg.predictor
    assert predictor_datamodule(flow_cfg, "gt", 4).motion, "trains on the stored flow"
    entries = {k: v for k, v in cfg.predictors.items() if v.family == "double_prong_flow"}
    assert {k: v.mask_source for k, v in entries.items()} == {
        "double_prong_flow_ego": "predicted",
        "double_prong_flow_gt_ego": "gt",
        "double_prong_flow_none_ego": "none",
    }
    assert {v.ego_motion for v in entries.values()} == {"compensated"}


def test_an_override_of_a_key_a_family_may_not_set_is_refused():
    from dynocc.errors import ConfigError

    with pytest.raises(ConfigError, match="predictor.training.double_prong_flow"):
        _composed(["+predictor.training.double_prong_flow.window=12"])


def test_cached_windows_are_the_uncached_items_with_crops_and_a_byte_limit(tmp_path):
    """``cache_windows``: each window's warp is kept after its first read (masks as bool)
    and every item, cropped or not, equals the uncached dataset's; over ``cache_bytes`` a
    window is simply warped again."""
    from dynocc.lit.predictor_data import SequenceDataset
    from dynocc.store.grids import SegmentGrids, write_manifest, write_segment_grids

    frames, size = 10, 32
    rng = np.random.default_rng(2)
    eogm = np.zeros((frames, 2, size, size), np.float32)
    eogm[:, 1] = 0.6 + 0.05 * rng.random((frames, size, size))
    dynamic = np.zeros((frames, size, size), bool)
    for t in range(frames):  # a 4 x 4 box moving one cell per frame, dynamic
        eogm[t, 0, 6:10, 2 + t : 6 + t], eogm[t, 1, 6:10, 2 + t : 6 + t] = 0.95, 0.0
        dynamic[t, 6:10, 2 + t : 6 + t] = True
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 0, 3] = 0.8 * np.arange(frames)  # 8 m/s along x and a drift: the warp moves cells
    poses[:, 1, 3] = 0.1 * np.arange(frames) ** 2 / frames
    segment = SegmentGrids(
        name="drive",
        timestamps_us=np.arange(frames, dtype=np.int64) * 100_000,
        poses=poses,
        sgm=np.ones((frames, size, size), np.uint8),
        eogm=eogm.astype(np.float16),
        dynamic_mask=dynamic,
        rgm=np.zeros((frames, 1, size, size), np.uint8),
        rgm_offsets=np.array([5], np.int64),
        rgm_valid=np.ones((frames, 1), bool),
        resolution_m=RES,
    )
    write_segment_grids(tmp_path / "segments" / "drive.npz", segment)
    entry = {"name": "drive", "file": "segments/drive.npz", "frames": frames, "split": "train"}
    write_manifest(tmp_path / "manifest.json", [entry])
    options = dict(window=6, mask_source="gt", reference_frame=3, crop_cells=16, motion=False)
    plain = SequenceDataset(tmp_path, "train", **options)
    cached = SequenceDataset(tmp_path, "train", cache_windows=True, **options)
    limited = SequenceDataset(tmp_path, "train", cache_windows=True, cache_bytes=1, **options)
    for epoch in range(2):
        for index in range(len(plain)):
            items = []
            for dataset in (plain, cached, limited):
                torch.manual_seed(10 * epoch + index)
                items.append(dataset[index])
            for key, value in items[0].items():
                for other in items[1:]:
                    if torch.is_tensor(value):
                        assert other[key].dtype == value.dtype, key
                        assert torch.equal(other[key], value), (epoch, index, key)
                    else:
                        assert other[key] == value, key
        whole = cached.item(0, crop=False)
        assert torch.equal(whole["fixed_masses"], plain.item(0, crop=False)["fixed_masses"])
    assert len(cached._fixed_cache) == len(plain) and not limited._fixed_cache
    assert limited._segments.max_bytes == 1 and plain._segments.max_bytes is None
    assert cached._fixed_cache[0]["mask"].dtype == torch.bool
    whole["fixed_masses"].add_(1.0)  # a caller's in-place change does not reach the cache
    assert torch.equal(
        cached.item(0, crop=False)["fixed_masses"], plain.item(0, crop=False)["fixed_masses"]
    )


# ----------------------------------------------------------------------------- forecast flow


def _motion_window(size: int = 64, length: int = 8, speed: int = 2, poses=None):
    """One window of a 4 x 5 box at rows 6..9 (ahead of the ego) moving ``speed`` columns per
    frame (vehicle ``-y``) in every frame's own grid, with what the motion metrics read: the
    store's backward flow ``(0, +speed * RES)`` metres on the box, ``object_id`` 0 there,
    an SGM (occupied on the box, free elsewhere); a still ego unless ``poses`` are given."""
    from dynocc.grids import Cell

    masses = torch.zeros(length, 2, size, size)
    masses[:, 1] = 0.9
    mask = torch.zeros(length, 1, size, size)
    flow = torch.zeros(length, 2, size, size)
    for t in range(length):
        rows, cols = slice(6, 10), slice(2 + speed * t, 7 + speed * t)
        masses[t, :, rows, cols] = torch.tensor([0.95, 0.0]).view(2, 1, 1)
        mask[t, 0, rows, cols] = 1.0
        flow[t, 1, rows, cols] = speed * RES
    sgm = torch.where(mask[:, 0] > 0.5, int(Cell.OCCUPIED), int(Cell.FREE)).to(torch.uint8)
    if poses is None:
        poses = torch.eye(4, dtype=torch.float64).expand(length, 4, 4).clone()
    return {
        "masses": masses,
        "mask": mask,
        "true_mask": mask.clone(),
        "poses": poses,
        "flow": flow,
        "object_id": torch.where(mask[:, 0] > 0.5, 0, -1),
        "sgm": sgm,
        "motion_labels": torch.tensor(True),
    }


def _flow_module(bias=(0.0, 0.0), **options):
    """An untrained flow model whose velocity is ``bias`` (cells per frame) everywhere."""
    module = PredictorModule(
        "double_prong_flow", SMALL, observed=5, ego_motion="compensated", **options
    )
    with torch.no_grad():
        module.model.velocity_head.bias.copy_(torch.tensor(bias))
    return module.eval()


def _tested_flow_epe(module, item) -> float:
    import lightning as L

    trainer = L.Trainer(
        accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False
    )
    loader = torch.utils.data.DataLoader([item], batch_size=1)
    trainer.test(module, dataloaders=loader, verbose=False)
    return float(module.test_summary["flow_epe"])


def test_the_carried_velocity_is_the_mass_weighted_mean_of_what_arrives():
    from dynocc.models.double_prong_flow import carried_velocity

    occupied = torch.zeros(1, 8, 8)
    occupied[0, 3, 2], occupied[0, 3, 4] = 0.2, 0.6
    velocity = torch.zeros(1, 2, 8, 8)
    velocity[0, 1, 3, 2] = -2.0  # two columns per frame (vehicle -y); the other cell stands
    carried = carried_velocity(occupied, velocity, steps=2)
    # step 1: both reach column 4, (0.2 * -2 + 0.6 * 0) / 0.8; step 2: apart again
    assert carried[0, 0, 1, 3, 4] == pytest.approx(-0.5)
    assert carried[0, 1, 1, 3, 6] == -2.0 and carried[0, 1, 1, 3, 4] == 0.0
    reached = torch.zeros(2, 8, 8, dtype=torch.bool)
    reached[0, 3, 4], reached[1, 3, 4], reached[1, 3, 6] = True, True, True
    assert (carried[0].abs().sum(1)[~reached] == 0).all(), "0 where nothing moved in"


def test_a_set_velocity_scores_flow_epe_zero_and_the_masses_are_unchanged():
    """The velocity head's bias set to the box's true velocity (0, -2) cells per frame: the
    forecast's flow is the store's (0, +2 RES) metres on the moved box, so ``Trainer.test``
    scores a flow EPE of 0; the masses are ``predict_future``'s bit for bit."""
    item = _motion_window()
    module = _flow_module(bias=(0.0, -2.0))
    batch = {k: v[None] for k, v in item.items()}
    with torch.no_grad():
        masses, flow = module.forecast_with_flow(batch)
        assert torch.equal(masses, module.predict_future(batch))
    assert flow.shape == (1, 3, 2, 64, 64) and flow.dtype == torch.float32
    box = batch["true_mask"][0, 5:, 0] > 0.5  # where the box truly is in frames 5 .. 7
    moved = flow[0].abs().sum(1) > 0
    assert torch.equal(moved, box), "the flow lies on the moved box and nowhere else"
    np.testing.assert_allclose(flow[0, :, 1][box].numpy(), 2 * RES, rtol=1e-6)
    assert (flow[0, :, 0] == 0).all()
    assert _tested_flow_epe(module, item) == pytest.approx(0.0, abs=1e-6)


def test_an_untrained_model_forecasts_no_motion_so_its_epe_is_the_true_speed():
    item = _motion_window()
    module = _flow_module()
    with torch.no_grad():
        _, flow = module.forecast_with_flow({k: v[None] for k, v in item.items()})
    assert (flow == 0).all()
    assert _tested_flow_epe(module, item) == pytest.approx(2 * RES, rel=1e-6)


def test_the_masses_of_a_trained_looking_model_are_unchanged_by_the_flow():
    _, _, batch = _random_window(seed=5)
    torch.manual_seed(2)
    module = PredictorModule(
        "double_prong_flow", SMALL, observed=4, ego_motion="compensated", outside_fill="border"
    ).eval()
    torch.nn.init.normal_(module.model.velocity_head.weight, std=0.3)
    torch.nn.init.normal_(module.model.refine_offsets.weight, std=0.1)
    with torch.no_grad():
        masses, flow = module.forecast_with_flow(batch)
        assert torch.equal(masses, module.predict_future(batch))
    assert flow.abs().sum() > 0 and torch.isfinite(flow).all()
    copy = PredictorModule("prednet", {"stack_sizes": [2, 4]}, observed=4)
    assert copy.forecast_with_flow(batch)[1] is None, "a family without motion has no flow"


@pytest.mark.parametrize("pose_source", ["recorded", "constant_velocity"])
def test_with_a_turning_ego_the_flow_turns_into_each_future_frames_axes(pose_source):
    """The ego drives and turns 0.15 rad per frame; the box moves at a world velocity ``u``
    (metres per frame), the velocity head's bias ``R_{k-1}^T u / RES`` (the fixed frame's
    axes). Each future frame ``t``'s flow is the store's ``-R_t^T u`` (ego motion removed,
    frame ``t``'s axes) on the cells holding the moved box, 0 elsewhere: the fixed-frame
    flow carried by the object baselines' rule (nearest cell, rotated)."""
    from dynocc.grids.warp import relative_se2 as relative_se2_numpy
    from dynocc.grids.warp import se2_matrix
    from dynocc.lit.ego_frame import future_poses
    from dynocc.object_baselines import _flow_into_frame

    length, observed, yaw_rate = 8, 5, 0.15
    poses = np.tile(np.eye(4), (length, 1, 1))
    for t in range(length):
        planar = se2_matrix(0.9 * t, 0.1 * t * t, yaw_rate * t)
        poses[t, :2, :2], poses[t, :2, 3] = planar[:2, :2], planar[:2, 2]
    poses = torch.from_numpy(poses)
    item = _motion_window(poses=poses)
    u = np.array([0.4, -0.5])  # world metres per frame
    rotation_last = poses[observed - 1, :2, :2].numpy()
    bias = rotation_last.T @ u / RES
    module = _flow_module(bias=tuple(bias), future_poses=pose_source)
    batch = {k: v[None] for k, v in item.items()}
    with torch.no_grad():
        _, flow = module.forecast_with_flow(batch)
        fixed = module.family.predict_future_with_flow(module, module.network_batch(batch))[1]
    used = future_poses(batch["poses"], observed, pose_source)[0].numpy()
    spec = GridSpec(size=64, resolution_m=RES)
    ego = ego_footprint_mask(spec)
    for s in range(length - observed):
        t = observed + s
        transform = relative_se2_numpy(used[observed - 1], used[t])
        expected = _flow_into_frame(fixed[0, s].double().numpy(), transform, spec)
        expected[:, ego] = 0.0
        np.testing.assert_allclose(flow[0, s].numpy(), expected, atol=1e-6)
        cells = flow[0, s].abs().sum(0) > 0
        assert cells.sum() >= 20, "the moved box is in the future frame"
        truth = -used[t, :2, :2].T @ u  # the store's backward flow in frame t's axes
        np.testing.assert_allclose(
            flow[0, s][:, cells].numpy(),
            np.broadcast_to(truth[:, None], (2, int(cells.sum()))),
            atol=1e-5,
        )
        assert not np.allclose(truth, -u), "the frame did turn"


def test_object_mean_gives_each_object_the_mean_of_its_cells_and_leaves_the_rest():
    velocity = torch.zeros(2, 2, 4, 5)
    velocity[0, 0] = torch.arange(20, dtype=torch.float32).view(4, 5)
    velocity[0, 1] = -1.0
    velocity[1] = 3.0
    objects = torch.zeros(2, 4, 5, dtype=torch.long)
    objects[0, 0, :2] = 1  # values 0, 1 -> mean 0.5
    objects[0, 2:, 3:] = 2  # values 13, 14, 18, 19 -> mean 16
    objects[1, 1, 1] = 1  # a one-cell object keeps its velocity
    got = object_mean(velocity.requires_grad_(), objects)
    expected = velocity.detach().clone()
    expected[0, 0, 0, :2] = 0.5
    expected[0, 0, 2:, 3:] = 16.0
    torch.testing.assert_close(got.detach(), expected)
    # each of an object's n cells passes 1 / n of the object's gradient on
    got[0, 0, 2, 3].backward()
    grad = torch.zeros(4, 5)
    grad[2:, 3:] = 0.25
    torch.testing.assert_close(velocity.grad[0, 0], grad)
    assert (velocity.grad[1] == 0).all() and (velocity.grad[0, 1] == 0).all()


def test_the_tracker_numbers_each_tracks_cells_beside_the_prior():
    batch = _moving_box_batch(speed=2)
    second = batch["mask"].clone()
    for t in range(8):  # a second box, still, rows 20-22, columns 20-22
        second[:, t, 0, 20:23, 20:23] = 1.0
    prior, objects = tracker_prior_and_objects(batch["masses"], second, batch["poses"], 5, RES)
    box = batch["mask"][:, 4, 0] > 0.5
    assert objects.shape == (2, 32, 32) and objects.dtype == torch.int64
    numbers = [set(objects[b][box[b]].tolist()) for b in range(2)]
    assert all(len(n) == 1 and 0 not in n for n in numbers)
    still = objects[:, 20:23, 20:23]
    assert (still > 0).all() and (still != objects[:, 10:11, 10:11]).all()
    assert (objects[:, 0:5, 25:30] == 0).all()
    np.testing.assert_allclose(prior[:, 1][box].numpy(), -2.0, atol=1e-5)
    np.testing.assert_allclose(prior[:, :, 20:23, 20:23].numpy(), 0.0, atol=1e-5)


def test_the_untrained_rigid_model_is_the_copy_too():
    _, _, batch = _random_window(seed=5)
    outputs = []
    for rigid in (False, True):
        module = PredictorModule(
            "double_prong_flow",
            {**SMALL, "rigid_objects": rigid},
            observed=4,
            ego_motion="compensated",
            mask_source="gt",
        ).eval()
        with torch.no_grad():
            outputs.append(module.predict_future(batch).numpy())
    np.testing.assert_array_equal(outputs[1], outputs[0])


def test_a_repeated_window_is_tracked_once_and_a_changed_one_again(monkeypatch):
    import dynocc.motion_prior as motion_prior

    calls = []
    track = motion_prior.object_tracks_from_masks

    def counted(*args, **kwargs):
        calls.append(1)
        return track(*args, **kwargs)

    monkeypatch.setattr(motion_prior, "object_tracks_from_masks", counted)
    monkeypatch.setattr(motion_prior, "_track_memo", type(motion_prior._track_memo)())
    batch = _moving_box_batch(speed=2)  # two windows of the same box
    args = (batch["masses"], batch["mask"], batch["poses"], 5, RES)
    first = tracker_prior_and_objects(*args)
    assert len(calls) == 1  # the second window is the first one's twin
    torch.testing.assert_close(first[0][1], first[0][0], rtol=0, atol=0)
    again = tracker_prior_and_objects(*args)
    assert len(calls) == 1
    for a, b in zip(first, again):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    moved = batch["mask"].clone()
    moved[1] = torch.roll(moved[1], shifts=3, dims=-1)  # the second window's box elsewhere
    prior, objects = tracker_prior_and_objects(batch["masses"], moved, batch["poses"], 5, RES)
    assert len(calls) == 2  # only the changed window was tracked again
    torch.testing.assert_close(prior[0], first[0][0], rtol=0, atol=0)
    assert not torch.equal(objects[1], first[1][1])
    np.testing.assert_allclose(prior[1, 1][moved[1, 4, 0] > 0.5].numpy(), -2.0, atol=1e-5)
    prior.add_(1.0)  # a caller's change to its batch does not reach the remembered window
    remembered = list(motion_prior._track_memo.values())
    assert remembered and all(not a.flags.writeable for pair in remembered for a in pair)
    torch.testing.assert_close(tracker_prior_and_objects(*args)[0], first[0], rtol=0, atol=0)


def test_grow_mask_follows_occupied_cells_only_and_stops_after_its_cells():
    from dynocc.models.double_prong_flow import grow_mask

    occupied = torch.zeros(1, 1, 7, 12)
    occupied[0, 0, 3, 0:6] = 1.0  # a bar of six cells ...
    occupied[0, 0, 3, 7:12] = 1.0  # ... a free cell, then another bar
    occupied[0, 0, 0, 0:3] = 1.0  # occupied, but two free rows away from the bar
    mask = torch.zeros_like(occupied)
    mask[0, 0, 3, 0] = 1.0
    assert grow_mask(mask, occupied, 0) is mask
    for cells in (1, 2, 4):
        grown = grow_mask(mask, occupied, cells)[0, 0]
        expected = torch.zeros(7, 12)
        expected[3, : min(cells, 5) + 1] = 1.0  # along the bar, one cell per step
        torch.testing.assert_close(grown, expected)
    # never across the free gap (column 6), never onto the row-0 cells beyond two free rows
    grown = grow_mask(mask, occupied, 20)[0, 0]
    assert grown[3, :6].eq(1).all() and grown[3, 6:].eq(0).all() and grown[0].eq(0).all()
    # a marked free cell seeds the occupied cells beside it; unmarked free cells stay free
    free_seed = torch.zeros_like(mask)
    free_seed[0, 0, 3, 6] = 1.0
    grown = grow_mask(free_seed, occupied, 2)[0, 0]
    expected = torch.zeros(7, 12)
    expected[3, 4:9] = 1.0  # two cells along each bar, the seed itself kept
    torch.testing.assert_close(grown, expected)
    # 8-neighbour steps: a diagonal chain of occupied cells is followed, one cell a step
    diagonal = torch.eye(6).view(1, 1, 6, 6)
    seed = torch.zeros_like(diagonal)
    seed[0, 0, 0, 0] = 1.0
    torch.testing.assert_close(
        grow_mask(seed, diagonal, 2)[0, 0].diagonal(), torch.tensor([1.0, 1, 1, 0, 0, 0])
    )
    # a soft mask: grown cells take the neighbour's value and no cell falls
    soft = mask * 0.7
    soft[0, 0, 3, 4] = 0.9
    grown = grow_mask(soft, occupied, 1)[0, 0]
    assert torch.all(grown >= soft[0, 0])
    torch.testing.assert_close(grown[3, :6], torch.tensor([0.7, 0.7, 0.0, 0.9, 0.9, 0.9]))
    with pytest.raises(ValueError, match="cells must be >= 0"):
        grow_mask(mask, occupied, -1)


def test_the_family_moves_a_partly_masked_box_whole_with_a_grown_mask(monkeypatch):
    """Part of a moving box is masked: with growth the whole box is in the dynamic layer
    (and so moves), without it only the masked part does; the flow-only loss weights the
    same grown layer."""
    import dynocc.lit.families.double_prong_flow as family_module

    weighted = []

    def recording_flow_loss(velocity, flow, labelled, layer_cells, resolution_m):
        weighted.append(layer_cells[:, 0].clone())
        return family_module_flow_loss(velocity, flow, labelled, layer_cells, resolution_m)

    family_module_flow_loss = family_module.flow_loss
    monkeypatch.setattr(family_module, "flow_loss", recording_flow_loss)
    batch = _moving_box_batch(speed=2)
    batch["mask"][:, :, :, :, :] = 0.0
    for t in range(8):  # only the box's first two columns of every frame are marked
        batch["mask"][:, t, 0, 10:14, 2 + 2 * t : 4 + 2 * t] = 1.0
    layers, masks = {}, {}
    for growth in (0, 3):
        module = PredictorModule(
            "double_prong_flow",
            {**SMALL, "mask_growth_cells": growth},
            observed=5,
            ego_motion="compensated",
            mask_source="gt",
            full_weight=0.0,
        ).eval()
        with torch.no_grad():
            out = module.family.prongs(module, batch, steps=2)
            _, parts = module.family.losses(module, batch, None)  # full_weight 0: flow only
        layers[growth], masks[growth] = out["layer"][:, 0], out["mask"][:, 4, 0]
        assert "occupancy" not in parts and torch.isfinite(parts["flow"])
        torch.testing.assert_close(weighted[-1], masks[growth])  # the box is all occupied
    box = batch["true_mask"][:, 4, 0] > 0.5
    assert (layers[0][box] > 0).float().mean() == pytest.approx(0.4)  # 2 of 5 columns
    assert (layers[3][box] > 0).all()
    assert (masks[3][box] == 1).all()
    assert (masks[3][~box] == 0).all()  # the free ground around the box never joins
    with pytest.raises(ValueError, match="mask_growth_cells"):
        PredictorModule(
            "double_prong_flow", {**SMALL, "mask_growth_cells": -1}, ego_motion="compensated"
        )
