"""Sequence windows, the two training modes and evaluation of ``dynocc.lit.predictor``."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from dynocc.lit.families.prednet import time_weights, weighted_layer0_loss
from dynocc.lit.predictor import PredictorModule
from dynocc.lit.predictor_data import PredictorDataModule, SequenceDataset
from dynocc.store.grids import SegmentGrids, read_segment_grids, write_manifest, write_segment_grids
from dynocc.store.masks import write_masks

torch.set_num_threads(1)

SIZE, FRAMES, T, OBSERVED = 32, 14, 6, 2
TINY = {
    "double_prong": {"static_stack": (2, 8, 16), "dynamic_stack": (2, 8)},
    "prednet": {"stack_sizes": (2, 8)},
    "predrnnpp": {"num_hidden": (8, 8), "filter_size": 3, "patch_size": 4},
    "mim": {"num_hidden": (8, 8), "filter_size": 3, "patch_size": 4},
}


def make_segment(name: str, frames: int, moving: bool, rng: np.random.Generator) -> SegmentGrids:
    """Free background, a static 6x6 block and (``moving``) a 4x4 square moving 1 cell per
    frame along x, marked dynamic."""
    eogm = np.zeros((frames, 2, SIZE, SIZE), np.float32)
    eogm[:, 1] = 0.6 + 0.05 * rng.random((frames, SIZE, SIZE))
    eogm[:, 0, 20:26, 20:26], eogm[:, 1, 20:26, 20:26] = 0.95, 0.0
    dynamic = np.zeros((frames, SIZE, SIZE), bool)
    if moving:
        for t in range(frames):
            x = 2 + t
            eogm[t, 0, 6:10, x : x + 4], eogm[t, 1, 6:10, x : x + 4] = 0.95, 0.0
            dynamic[t, 6:10, x : x + 4] = True
    return SegmentGrids(
        name=name,
        timestamps_us=np.arange(frames, dtype=np.int64) * 100_000,
        poses=np.tile(np.eye(4), (frames, 1, 1)),
        sgm=np.ones((frames, SIZE, SIZE), np.uint8),
        eogm=eogm.astype(np.float16),
        dynamic_mask=dynamic,
        rgm=np.zeros((frames, 1, SIZE, SIZE), np.uint8),
        rgm_offsets=np.array([5], np.int64),
        rgm_valid=np.ones((frames, 1), bool),
        resolution_m=1 / 3,
    )


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("store")
    rng = np.random.default_rng(0)
    layout = [("a", "train", True), ("b", "train", False), ("c", "val", True), ("d", "test", True)]
    entries = []
    for name, split, moving in layout:
        write_segment_grids(
            root / "segments" / f"{name}.npz", make_segment(name, FRAMES, moving, rng)
        )
        entries.append(
            {"name": name, "file": f"segments/{name}.npz", "frames": FRAMES, "split": split}
        )
    write_manifest(root / "manifest.json", entries)
    return root


def test_the_dataset_gives_the_coverage_of_the_whole_grid_before_the_crop(tmp_path):
    """``fixed_valid``: where each frame's grid reaches into the reference frame's, on the
    whole grid, then cropped like every other tensor of the window."""
    from dynocc.grids import GridSpec
    from dynocc.grids.raytrace import ego_footprint_mask
    from dynocc.lit.ego_frame import reference_coverage, reference_footprints

    segment = make_segment("drive", FRAMES, True, np.random.default_rng(1))
    segment.poses[:, 0, 3] = 0.8 * np.arange(FRAMES)  # 8 m/s along x
    write_segment_grids(tmp_path / "segments" / "drive.npz", segment)
    entry = {"name": "drive", "file": "segments/drive.npz", "frames": FRAMES, "split": "train"}
    write_manifest(tmp_path / "manifest.json", [entry])
    item = SequenceDataset(tmp_path, "train", window=T, mask_source="gt", reference_frame=3)[0]
    ego = torch.from_numpy(ego_footprint_mask(GridSpec(size=SIZE, resolution_m=1 / 3)))
    expected = reference_coverage(item["poses"][None], 3, SIZE, 1 / 3, ego)[0]
    assert torch.equal(item["fixed_valid"], expected)
    footprints = reference_footprints(item["poses"][None], 3, ego, 1 / 3)[0]
    assert torch.equal(item["fixed_footprint"], footprints) and torch.equal(footprints[3, 0], ego)
    inside = reference_coverage(item["poses"][None], 3, SIZE, 1 / 3)[0]
    assert inside[3].all() and not inside[-1].all() and not inside[0].all()
    torch.manual_seed(4)
    cropped = SequenceDataset(
        tmp_path, "train", window=T, mask_source="gt", reference_frame=3, crop_cells=16
    )[0]
    torch.manual_seed(4)
    top, left = int(torch.randint(0, SIZE - 15, ())), int(torch.randint(0, SIZE - 15, ()))
    for key, whole in (("fixed_valid", expected), ("fixed_footprint", footprints)):
        assert torch.equal(cropped[key], whole[..., top : top + 16, left : left + 16])
    # The starting masses of the cells the ego leaves: the mean of the covered targets on the
    # reference footprint after the reference frame, over whole grids of every window.
    dataset = SequenceDataset(
        tmp_path, "train", window=T, mask_source="gt", reference_frame=3, crop_cells=16
    )
    total, cells = torch.zeros(2, dtype=torch.float64), 0
    for index in range(len(dataset)):
        whole = dataset.item(index, crop=False)
        assert whole["masses"].shape[-1] == SIZE
        vacated = whole["fixed_valid"][4:, 0] & ego
        total += whole["fixed_masses"][4:].permute(1, 0, 2, 3)[:, vacated].double().sum(1)
        cells += int(vacated.sum())
    assert cells > 0
    estimate = dataset.vacated_footprint_masses(4)
    np.testing.assert_allclose(estimate, (total / cells).numpy(), atol=1e-6)
    assert 0.6 < estimate[1] < 0.66, "the segment's free background (m_F 0.6 to 0.65)"
    with pytest.raises(ValueError, match="reference_frame"):
        dataset.vacated_footprint_masses(6)


def first_batch(store: Path, split: str = "train", batch: int = 2) -> dict:
    data = SequenceDataset(store, split, window=T, require_dynamic=True)
    return next(iter(torch.utils.data.DataLoader(data, batch_size=batch)))


# ----------------------------------------------------------------------------- data


def test_window_shapes_and_strides(store):
    train = SequenceDataset(store, "train", window=T)
    assert len(train) == 2 * (FRAMES - T + 1)
    item = train[0]
    assert item["masses"].shape == (T, 2, SIZE, SIZE) and item["masses"].dtype == torch.float32
    assert item["mask"].shape == item["true_mask"].shape == (T, 1, SIZE, SIZE)
    assert item["segment"] == "a" and item["start"] == 0
    test = SequenceDataset(store, "test", window=T)
    starts = [test[i]["start"] for i in range(len(test))]
    assert starts == [0, T]  # non-overlapping, last partial window dropped
    assert len(SequenceDataset(store, "train", window=T, max_windows=3)) == 3


def test_mask_sources(store, tmp_path):
    grids = read_segment_grids(store / "segments" / "a.npz")
    gt = SequenceDataset(store, "train", window=T)[1]
    assert torch.equal(gt["mask"][:, 0].bool(), torch.from_numpy(grids.dynamic_mask[1 : 1 + T]))
    assert torch.equal(gt["mask"], gt["true_mask"])
    none = SequenceDataset(store, "train", window=T, mask_source="none")[1]
    assert not none["mask"].any() and torch.equal(none["true_mask"], gt["true_mask"])
    rng = np.random.default_rng(1)
    predicted = {}
    for name in "ab":
        predicted[name] = rng.random((FRAMES, SIZE, SIZE)) < 0.3
        write_masks(tmp_path / "segments" / f"{name}.npz", predicted[name], predicted[name] * 0.9)
    item = SequenceDataset(store, "train", window=T, mask_source="predicted", masks_dir=tmp_path)[1]
    assert torch.equal(item["mask"][:, 0].bool(), torch.from_numpy(predicted["a"][1 : 1 + T]))
    assert torch.equal(item["true_mask"], gt["true_mask"])


def test_require_dynamic_drops_static_windows(store):
    data = SequenceDataset(store, "train", window=T, require_dynamic=True)
    assert {data[i]["segment"] for i in range(len(data))} == {"a"}
    assert all(data[i]["true_mask"].any() for i in range(len(data)))


def test_datamodule_seeded_shuffle(store):
    def order(seed: int) -> list[int]:
        dm = PredictorDataModule(store, window=T, batch_size=4, require_dynamic=False, seed=seed)
        dm.setup("fit")
        return [int(s) for b in dm.train_dataloader() for s in b["start"]]

    assert order(3) == order(3)
    dm = PredictorDataModule(store, window=T, batch_size=4, seed=0)
    dm.setup("test")
    assert len(dm.dataset("test")) == 2


# ----------------------------------------------------------------------------- losses


def test_time_weights_ignore_frame_zero():
    w = time_weights(T)
    assert w[0] == 0 and torch.allclose(w[1:], torch.full((T - 1,), 1 / (T - 1)))
    errors = torch.rand(3, T, 2)
    changed = errors.clone()
    changed[:, 0] = 1e6
    assert torch.allclose(weighted_layer0_loss(errors), weighted_layer0_loss(changed))
    assert torch.allclose(weighted_layer0_loss(errors), errors[:, 1:, 0].mean())


@pytest.mark.parametrize("name", list(TINY))
def test_mode2_feeds_back_its_own_outputs(store, name):
    torch.manual_seed(0)
    module = PredictorModule(name, TINY[name], mode=2, observed=OBSERVED).eval()
    batch = first_batch(store)
    noisy = {**batch, "masses": batch["masses"].clone(), "mask": batch["mask"].clone()}
    noisy["masses"][:, OBSERVED:] = torch.rand_like(noisy["masses"][:, OBSERVED:])
    noisy["mask"][:, OBSERVED:] = torch.rand_like(noisy["mask"][:, OBSERVED:]).round()
    with torch.no_grad():
        clean, perturbed = module.predict_future(batch), module.predict_future(noisy)
        loss, _ = module.compute_loss(batch)
    assert clean.shape == (2, T - OBSERVED, 2, SIZE, SIZE)
    assert torch.equal(clean, perturbed)
    assert torch.isfinite(loss)
    assert module.parameter_count > 0


def test_nan_batch_raises(store):
    module = PredictorModule("prednet", TINY["prednet"], mode=1, observed=OBSERVED)
    batch = first_batch(store)
    batch["masses"][0, 3, 0, 5, 5] = float("nan")
    with pytest.raises(FloatingPointError, match="non-finite"):
        module.training_step(batch, 0)


# ----------------------------------------------------------------------------- training


class _Fixed(torch.utils.data.Dataset):
    def __init__(self, batch: dict):
        self.items = [{k: v[i] for k, v in batch.items()} for i in range(len(batch["start"]))]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict:
        return self.items[i]


def _fit(module: PredictorModule, batch: dict, steps: int, precision: str = "32-true") -> None:
    loader = torch.utils.data.DataLoader(_Fixed(batch), batch_size=len(batch["start"]))
    trainer = L.Trainer(
        max_steps=steps,
        precision=precision,
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        gradient_clip_val=1.0,
    )
    trainer.fit(module, loader)


def _loss(module: PredictorModule, batch: dict) -> float:
    with torch.no_grad():
        return float(module.compute_loss(batch)[0])


@pytest.mark.parametrize("name", ["double_prong", "predrnnpp"])
def test_mode1_then_mode2_training(store, name):
    torch.manual_seed(0)
    batch = first_batch(store)
    mode1 = PredictorModule(name, TINY[name], mode=1, observed=OBSERVED, lr=1e-2)
    before = _loss(mode1, batch)
    _fit(mode1, batch, 15)
    after = _loss(mode1, batch)
    assert after < before

    mode2 = PredictorModule(name, TINY[name], mode=2, observed=OBSERVED, lr=1e-3, ss_steps=4)
    mode2.load_model_weights(mode1.model.state_dict())
    start = _loss(mode2, batch)
    _fit(mode2, batch, 5)
    end = _loss(mode2, batch)
    assert np.isfinite(start) and np.isfinite(end)
    if name == "predrnnpp":
        assert mode2.family.teacher_forcing_probability(mode2) == 0.0


def test_validation_logs_mse(store):
    module = PredictorModule("prednet", TINY["prednet"], mode=2, observed=OBSERVED)
    dm = PredictorDataModule(store, window=T, batch_size=2)
    trainer = L.Trainer(
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    (metrics,) = trainer.validate(module, datamodule=dm)
    assert {"val/mse", "val/loss", "val/dynamic_mse"} <= set(metrics)
    assert 0 <= metrics["val/dynamic_mse"] <= metrics["val/mse"] <= 1


def test_nan_stops_trainer_and_checkpoint_round_trip(store, tmp_path):
    batch = first_batch(store)
    module = PredictorModule("prednet", TINY["prednet"], mode=1, observed=OBSERVED, lr=1e-2)
    loader = torch.utils.data.DataLoader(_Fixed(batch), batch_size=2)
    trainer = L.Trainer(
        max_steps=1,
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    trainer.fit(module, loader)
    path = tmp_path / "mode1.ckpt"
    trainer.save_checkpoint(path)
    loaded = PredictorModule.load_from_checkpoint(path, weights_only=False)
    assert loaded.parameter_count == module.parameter_count
    mode2 = PredictorModule("prednet", TINY["prednet"], mode=2, observed=OBSERVED)
    mode2.load_model_weights(path)
    for key, value in module.model.state_dict().items():
        assert torch.equal(mode2.model.state_dict()[key], value)
    bad = {**batch, "masses": batch["masses"].clone()}
    bad["masses"][:, 2] = float("nan")
    trainer = L.Trainer(
        max_steps=1,
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    with pytest.raises(FloatingPointError, match="non-finite loss at step"):
        trainer.fit(mode2, torch.utils.data.DataLoader(_Fixed(bad), batch_size=2))


def test_trivial_forecaster_through_trainer_test_matches_numpy(store):
    """Trainer.test of the last-frame baseline on the two non-overlapping test windows gives
    the MSE of the repeated last observed frame computed by hand, per step and overall, with
    the standard error over the two windows; the moving square makes the error grow with the
    horizon."""
    from dynocc.lit.evaluation import BaselineModule

    module = BaselineModule("last_frame", observed=OBSERVED)
    dm = PredictorDataModule(store, window=T, batch_size=1)
    trainer = L.Trainer(
        accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False
    )
    trainer.test(module, datamodule=dm, verbose=False)
    grids = read_segment_grids(store / "segments" / "d.npz")
    eogm = grids.eogm.astype(np.float32)
    p = 0.5 * eogm[:, 0] + 0.5 * (1 - eogm[:, 1])
    per_window = []
    for start in (0, T):
        last = p[start + OBSERVED - 1]
        per_window.append([((last - p[start + t]) ** 2).mean() for t in range(OBSERVED, T)])
    per_window = np.array(per_window)
    summary = module.test_summary
    assert summary["num_sequences"] == 2
    np.testing.assert_allclose(summary["mse_per_step"], per_window.mean(axis=0), rtol=1e-5)
    assert summary["mse"] == pytest.approx(per_window.mean(), rel=1e-5)
    assert summary["mse_se"] == pytest.approx(
        per_window.mean(axis=1).std(ddof=1) / np.sqrt(2), rel=1e-4
    )
    assert np.all(np.diff(summary["dynamic_mse_per_step"]) > 0)
    assert np.all(np.diff(summary["image_similarity_per_step"]) >= 0)


def test_bf16_falls_back_to_fp32_on_a_cpu_without_it(monkeypatch):
    from dynocc.lit import precision

    monkeypatch.setattr(precision, "cpu_supports_bf16", lambda: False)
    assert precision.resolve_precision("bf16-mixed") == "32-true"
    assert precision.resolve_precision("bf16-mixed", accelerator="gpu") == "bf16-mixed"
    assert precision.resolve_precision("32-true") == "32-true"
    assert precision.resolve_precision("16-mixed") == "32-true", "float16 on a CPU is bf16"
    assert precision.resolve_precision("16-mixed", accelerator="gpu") == "16-mixed"
    monkeypatch.setattr(precision, "cpu_supports_bf16", lambda: True)
    assert precision.resolve_precision("bf16-mixed") == "bf16-mixed"
    assert precision.resolve_precision("16-mixed") == "bf16-mixed"


def test_bf16_mixed_training_learns_like_fp32(store):
    """Lightning's bf16-mixed on the CPU: the double prong's mode-1 loss falls as in fp32 and
    ends within a few percent of it (bf16 keeps 8 bits of mantissa in the autocast ops)."""
    from dynocc.lit.precision import cpu_supports_bf16, resolve_precision

    if not cpu_supports_bf16():
        pytest.skip("this CPU has no native bf16")
    batch = first_batch(store)
    losses = {}
    for precision in ("32-true", "bf16-mixed"):
        torch.manual_seed(0)
        module = PredictorModule(
            "double_prong", TINY["double_prong"], mode=1, observed=OBSERVED, lr=1e-2
        )
        before = _loss(module, batch)
        _fit(module, batch, 15, precision=resolve_precision(precision))
        losses[precision] = (before, _loss(module, batch))
    assert losses["32-true"][0] == losses["bf16-mixed"][0], "the same initial weights"
    for before, after in losses.values():
        assert after < 0.9 * before
    assert losses["bf16-mixed"][1] == pytest.approx(losses["32-true"][1], rel=0.1)


def test_bf16_mixed_validation_scores_as_fp32_does(store):
    """A validation pass under bf16-mixed (what a training epoch ends with) gives the
    validation MSE of fp32 to bf16's precision; its example figure's arrays are read from
    bf16 forecasts (the implicit double prong predicts in bf16)."""
    from dynocc.lit.precision import cpu_supports_bf16

    if not cpu_supports_bf16():
        pytest.skip("this CPU has no native bf16")
    batch = first_batch(store)
    loader = torch.utils.data.DataLoader(_Fixed(batch), batch_size=len(batch["start"]))
    scores = {}
    for precision in ("32-true", "bf16-mixed"):
        torch.manual_seed(0)
        module = PredictorModule("double_prong", TINY["double_prong"], mode=1, observed=OBSERVED)
        trainer = L.Trainer(
            precision=precision,
            accelerator="cpu",
            logger=False,
            enable_progress_bar=False,
            enable_model_summary=False,
        )
        (scores[precision],) = trainer.validate(module, loader, verbose=False)
    assert scores["bf16-mixed"]["val/mse"] == pytest.approx(scores["32-true"]["val/mse"], rel=0.05)


@pytest.mark.parametrize("name", ["double_prong", "prednet"])
def test_prediction_error_square_is_the_squared_version_of_the_mode2_loss(store, name):
    """``prediction_error="square"``: mode 2's loss of the double prong (fused and dynamic
    terms) and of PredNet is the mean squared error of the same predictions whose absolute
    error the paper's ``"abs"`` averages; anything else is refused."""
    batch = first_batch(store)
    losses = {}
    for kind in ("abs", "square"):
        torch.manual_seed(0)
        module = PredictorModule(
            name, TINY[name], mode=2, observed=OBSERVED, prediction_error=kind
        ).eval()
        with torch.no_grad():
            losses[kind] = module.compute_loss(batch)[0]
            masses, mask = batch["masses"], batch["mask"]
            out = module.model(masses, mask, observed=OBSERVED) if name == "double_prong" else None
    target = masses[:, 1:]
    with torch.no_grad():
        if name == "double_prong":
            fused, dynamic = out["fused"][:, 1:], out["dynamic"][:, 1:]
            dynamic_target = target * batch["true_mask"][:, 1:]
            expected = {
                "abs": 10 * (fused - target).abs().mean() + (dynamic - dynamic_target).abs().mean(),
                "square": 10 * (fused - target).pow(2).mean()
                + (dynamic - dynamic_target).pow(2).mean(),
            }
        else:
            predictions = module.model(masses, observed=OBSERVED)["predictions"][:, 1:]
            expected = {
                "abs": (predictions - target).abs().mean(),
                "square": (predictions - target).pow(2).mean(),
            }
    for kind in ("abs", "square"):
        torch.testing.assert_close(losses[kind], expected[kind])
    assert losses["square"] < losses["abs"]  # errors of masses in [0, 1]
    with pytest.raises(ValueError, match="prediction_error must be one of"):
        PredictorModule(name, TINY[name], prediction_error="huber")


def test_evaluation_without_the_training_loss_scores_the_same_forecast(store):
    """``score_training_loss = False`` (what ``evaluate`` sets) drops ``test/loss`` and its
    forward pass, and leaves every forecast metric as it was."""
    torch.manual_seed(0)
    module = PredictorModule("prednet", TINY["prednet"], mode=2, observed=OBSERVED).eval()
    dm = PredictorDataModule(store, window=T, batch_size=1)
    calls, summaries, logged = [], [], []
    compute_loss = module.compute_loss

    def counted(*args, **kwargs):
        calls.append(1)
        return compute_loss(*args, **kwargs)

    module.compute_loss = counted
    for score in (True, False):
        module.score_training_loss = score
        trainer = L.Trainer(
            accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False
        )
        (tested,) = trainer.test(module, datamodule=dm, verbose=False)
        summaries.append(module.test_summary)
        logged.append(set(tested))
    assert len(calls) == 2  # one loss per test window, in the first run only
    assert "test/loss" in logged[0] and "test/loss" not in logged[1]
    assert logged[0] - {"test/loss"} == logged[1]
    for key, value in summaries[0].items():
        np.testing.assert_array_equal(summaries[1][key], value)
