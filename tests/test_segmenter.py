"""Segmentation: losses, metrics, data, threshold baseline, training, resume and DDP."""

from __future__ import annotations

import itertools
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from dynocc.grids import Cell
from dynocc.lit.losses import (
    inverse_frequency_weights,
    lovasz_softmax,
    lovasz_softmax_flat,
    masked_cross_entropy,
)
from dynocc.lit.segmenter import SegmenterModule, WarmupExponential
from dynocc.lit.segmenter_data import (
    SegmentationDataset,
    SegmenterDataModule,
    segment_inputs,
    square_symmetry,
)
from dynocc.metrics.segmentation import (
    METRIC_NAMES,
    dilate,
    rgm_threshold_masks,
    segmentation_metrics,
    threshold_baseline_metrics,
)
from dynocc.store.grids import (
    SegmentGrids,
    StoreError,
    read_segment_grids,
    write_manifest,
    write_segment_grids,
)

torch.set_num_threads(1)  # the 2 shared cores: a second thread mostly waits (7x slower under load)

STORED_OFFSETS = (1, 2, 3)


# ----------------------------------------------------------------------------- helpers


def make_segment(name: str, frames: int, size: int, rng: np.random.Generator) -> SegmentGrids:
    """Free ground with an occluded corner, the ego at the centre, static occupied blocks and
    2x2 blobs moving 2 cells per frame on free ground (so a blob never overlaps where it was
    k >= 1 frames before). RGM(k) marks the cells whose known class changed between t - k and
    t, so dynamic == occupied & RGM exactly."""
    base = np.full((size, size), Cell.FREE, np.uint8)
    base[: size // 4, : size // 3] = Cell.OCCLUDED
    c = size // 2
    base[c - 1 : c + 2, c - 1 : c + 1] = Cell.EGO
    for _ in range(3):  # static blocks, L-shaped so that no grid has a symmetry
        i, j = rng.integers(size // 4, size - 4, 2)
        base[i : i + 3, j] = base[i + 2, j : j + 2] = Cell.OCCUPIED
    sgm = np.repeat(base[None], frames, axis=0)
    dynamic = np.zeros((frames, size, size), bool)
    taken = base != Cell.FREE
    placed = 0
    while placed < 2:
        di, dj = [(0, 2), (2, 0), (0, -2), (-2, 0)][rng.integers(4)]
        i, j = rng.integers(0, size - 1, 2)
        path = np.zeros((size, size), bool)
        cells = [(i + di * t, j + dj * t) for t in range(frames)]
        if not all(0 <= r <= size - 2 and 0 <= q <= size - 2 for r, q in cells):
            continue
        for r, q in cells:
            path[r : r + 2, q : q + 2] = True
        if (path & taken).any():
            continue
        taken |= np.pad(path, 1)[:-2, :-2] | np.pad(path, 1)[2:, 2:] | path  # keep blobs apart
        for t, (r, q) in enumerate(cells):
            sgm[t, r : r + 2, q : q + 2] = Cell.OCCUPIED
            dynamic[t, r : r + 2, q : q + 2] = True
        placed += 1
    rgm = np.zeros((frames, len(STORED_OFFSETS), size, size), np.uint8)
    valid = np.zeros((frames, len(STORED_OFFSETS)), bool)
    known = (sgm == Cell.FREE) | (sgm == Cell.OCCUPIED)
    for n, k in enumerate(STORED_OFFSETS):
        for t in range(k, frames):
            valid[t, n] = True
            rgm[t, n] = known[t] & known[t - k] & (sgm[t] != sgm[t - k])
    return SegmentGrids(
        name=name,
        timestamps_us=np.arange(frames, dtype=np.int64) * 100_000,
        poses=np.tile(np.eye(4), (frames, 1, 1)),
        sgm=sgm,
        eogm=np.zeros((frames, 2, size, size), np.float16),
        dynamic_mask=dynamic,
        rgm=rgm,
        rgm_offsets=np.array(STORED_OFFSETS, dtype=np.int64),
        rgm_valid=valid,
        resolution_m=1.0 / 3.0,
    )


def make_store(
    root: Path, splits: dict[str, int], frames: int = 6, size: int = 32, seed: int = 0
) -> Path:
    rng = np.random.default_rng(seed)
    entries = []
    for split, count in splits.items():
        for n in range(count):
            name = f"{split}{n}"
            write_segment_grids(root / f"{name}.npz", make_segment(name, frames, size, rng))
            entries.append({"name": name, "file": f"{name}.npz", "frames": frames, "split": split})
    write_manifest(root / "manifest.json", entries)
    return root


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    return make_store(tmp_path_factory.mktemp("store"), {"train": 2, "val": 1, "test": 1})


# ----------------------------------------------------------------------------- losses


def test_lovasz_is_zero_for_a_perfect_prediction():
    labels = torch.tensor([[[0, 1], [1, 0]]])
    logits = torch.stack([(labels == 0).float(), (labels == 1).float()], dim=1) * 50.0
    assert lovasz_softmax(logits, labels).item() == pytest.approx(0.0, abs=1e-6)


def test_lovasz_known_value():
    # Cell 0 is dynamic with p(dynamic) 0.8, cell 1 static with p(dynamic) 0.4.
    # Class 1 errors (0.2 on fg, 0.4 on bg): sorted grads (0.5, 0.5) -> 0.3.
    # Class 0 errors (0.2 on bg, 0.4 on fg): sorted grads (1, 0) -> 0.4. Mean 0.35.
    probs = torch.tensor([[0.2, 0.8], [0.6, 0.4]])
    labels = torch.tensor([1, 0])
    assert lovasz_softmax_flat(probs, labels).item() == pytest.approx(0.35)
    logits = probs.log().T.reshape(1, 2, 1, 2)
    assert lovasz_softmax(logits, labels.reshape(1, 1, 2)).item() == pytest.approx(0.35, rel=1e-5)


def test_lovasz_equals_one_minus_iou_for_hard_predictions():
    rng = np.random.default_rng(3)
    labels = torch.from_numpy(rng.integers(0, 2, 50))
    pred = torch.from_numpy(rng.integers(0, 2, 50))
    probs = torch.stack([(pred == 0).double(), (pred == 1).double()], dim=1)
    expected = []
    for c in (0, 1):
        inter = ((pred == c) & (labels == c)).sum().item()
        union = ((pred == c) | (labels == c)).sum().item()
        expected.append(1 - inter / union)
    assert lovasz_softmax_flat(probs, labels).item() == pytest.approx(np.mean(expected))


def test_lovasz_ignores_invalid_cells_and_passes_gradients():
    torch.manual_seed(0)
    logits = torch.randn(2, 2, 4, 4, requires_grad=True)
    labels = torch.randint(0, 2, (2, 4, 4))
    valid = torch.rand(2, 4, 4) > 0.4
    loss = lovasz_softmax(logits, labels, valid)
    flat = logits.softmax(1).permute(0, 2, 3, 1)[valid]
    assert loss.item() == pytest.approx(lovasz_softmax_flat(flat, labels[valid]).item())
    loss.backward()
    grad = logits.grad
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0
    assert (grad.permute(0, 2, 3, 1)[~valid] == 0).all()
    per_image = lovasz_softmax(logits, labels, valid, per_image=True)
    assert torch.isfinite(per_image)
    empty = lovasz_softmax(logits, labels, torch.zeros_like(valid))
    assert empty.item() == 0.0 and empty.requires_grad


def test_inverse_frequency_weights_and_weighted_cross_entropy():
    weights = inverse_frequency_weights([990, 10])
    assert weights.tolist() == pytest.approx([1.0, (0.99 + 0.001) / (0.01 + 0.001)], rel=1e-6)
    logits = torch.tensor([[[[2.0, 0.0, 1.0]], [[0.0, 1.0, 1.0]]]])  # (1, 2, 1, 3)
    labels = torch.tensor([[[0, 1, 1]]])
    valid = torch.tensor([[[True, True, False]]])
    w = torch.tensor([1.0, 3.0])
    nll = -torch.log_softmax(logits, 1)[0, :, 0, :]  # (2, 3)
    expected = (1.0 * nll[0, 0] + 3.0 * nll[1, 1]) / 4.0
    assert masked_cross_entropy(logits, labels, valid, w).item() == pytest.approx(expected.item())


# ----------------------------------------------------------------------------- metrics

HAND_TARGET = np.array([[1, 1, 0], [0, 0, 0], [0, 1, 0]], bool)
HAND_PRED = np.array([[1, 0, 0], [1, 0, 0], [0, 1, 0]], bool)
HAND_VALID = np.array([[1, 1, 1], [1, 1, 0], [1, 1, 0]], bool)
# Over valid cells: TP 2, FP 1, FN 1, TN 3.
HAND_EXPECTED = {
    "iou_static": 3 / 5,
    "iou_dynamic": 2 / 4,
    "iou_mean": (3 / 5 + 2 / 4) / 2,
    "precision_dynamic": 2 / 3,
    "recall_dynamic": 2 / 3,
}


def test_segmentation_metrics_hand_example():
    result = segmentation_metrics(HAND_PRED, HAND_TARGET, HAND_VALID)
    assert result == pytest.approx(HAND_EXPECTED)
    assert segmentation_metrics(
        torch.from_numpy(HAND_PRED), HAND_TARGET, HAND_VALID
    ) == pytest.approx(HAND_EXPECTED)
    empty = segmentation_metrics(np.zeros(4, bool), np.zeros(4, bool))
    assert empty["iou_dynamic"] == 0.0 and empty["iou_static"] == 1.0


class _PredictionInChannel(SegmenterModule):
    """Outputs the prediction stored in input channel 4 (tests the metric plumbing)."""

    def forward(self, x):
        dynamic = x[:, 4]
        return torch.stack([1.0 - 2.0 * dynamic, 2.0 * dynamic - 1.0], dim=1) * 5.0


def test_torchmetrics_path_agrees_with_the_pure_function():
    rng = np.random.default_rng(0)
    sgm = rng.choice([Cell.OCCLUDED, Cell.FREE, Cell.OCCUPIED, Cell.OCCUPIED], (6, 16, 16)).astype(
        np.uint8
    )
    sgm[0, :3, :3] = HAND_VALID * int(Cell.OCCUPIED) + ~HAND_VALID * int(Cell.FREE)
    target = rng.random((6, 16, 16)) < 0.3
    pred = rng.random((6, 16, 16)) < 0.3
    target[0, :3, :3], pred[0, :3, :3] = HAND_TARGET, HAND_PRED
    target &= sgm == Cell.OCCUPIED
    occupied = sgm == Cell.OCCUPIED
    one_hot = (sgm[:, None] == np.arange(4)[None, :, None, None]).astype(np.float32)
    inputs = np.concatenate([one_hot, pred[:, None].astype(np.float32)], axis=1)
    items = [
        {
            "input": torch.from_numpy(inputs[n]),
            "target": torch.from_numpy(target[n].astype(np.int64)),
            "valid": torch.from_numpy(occupied[n]),
        }
        for n in range(6)
    ]
    module = _PredictionInChannel(in_channels=5, width=0.125, log_figures=False)
    trainer = L.Trainer(
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    (result,) = trainer.validate(module, DataLoader(items, batch_size=4))
    expected = segmentation_metrics(pred, target, occupied)
    expected_all = segmentation_metrics(pred & occupied, target)
    for name in METRIC_NAMES:
        assert result[f"val/{name}"] == pytest.approx(expected[name], abs=1e-6), name
        assert result[f"val/{name}_all_cells"] == pytest.approx(expected_all[name], abs=1e-6), name
    # On the hand example alone (first frame, top-left 3x3 block) both agree with the known values.
    hand = [
        {
            "input": items[0]["input"][:, :3, :3],
            "target": items[0]["target"][:3, :3],
            "valid": items[0]["valid"][:3, :3],
        }
    ]
    (hand_result,) = trainer.validate(module, DataLoader(hand, batch_size=1), verbose=False)
    for name, value in HAND_EXPECTED.items():
        assert hand_result[f"val/{name}"] == pytest.approx(value, abs=1e-6), name


def test_lr_schedule_warms_up_then_decays_per_epoch():
    schedule = WarmupExponential(steps_per_epoch=4, warmup_epochs=1, decay_per_epoch=0.99)
    assert [schedule(s) for s in range(4)] == pytest.approx([0.25, 0.5, 0.75, 1.0])
    assert schedule(4) == pytest.approx(1.0)
    assert schedule(8) == pytest.approx(0.99)
    assert schedule(4 + 4 * 10) == pytest.approx(0.99**10)
    assert WarmupExponential(4, 0, 0.5)(2) == pytest.approx(0.5**0.5)


# ----------------------------------------------------------------------------- data


def test_dataset_channel_layout_and_skipped_frames(store):
    dataset = SegmentationDataset(store, "train", rgm_offsets=[3, 1])
    assert dataset.in_channels == 6
    assert len(dataset) == 2 * (6 - 3)  # frames 0..2 lack an RGM at offset 3
    assert {frame for _, frame in dataset.index} == {3, 4, 5}
    grids = read_segment_grids(store / "train1.npz")
    n = [i for i, (segment, frame) in enumerate(dataset.index) if (segment, frame) == (1, 4)][0]
    item = dataset[n]
    x = item["input"].numpy()
    assert x.shape == (6, 32, 32) and x.dtype == np.float32
    for cell in Cell:
        np.testing.assert_array_equal(x[int(cell)], grids.sgm[4] == cell)
    assert (x[:4].sum(0) == 1).all()
    np.testing.assert_array_equal(x[4], grids.rgm[4, 2])  # offset 3 is the third stored
    np.testing.assert_array_equal(x[5], grids.rgm[4, 0])  # offset 1 is the first stored
    np.testing.assert_array_equal(item["target"].numpy(), grids.dynamic_mask[4])
    np.testing.assert_array_equal(item["valid"].numpy(), grids.sgm[4] == Cell.OCCUPIED)
    assert item["target"].dtype == torch.int64 and item["valid"].dtype == torch.bool
    assert item["target"].sum() > 0

    sgm_only = SegmentationDataset(store, "train", rgm_offsets=[])
    assert sgm_only[0]["input"].shape == (4, 32, 32) and len(sgm_only) == 12
    assert len(SegmentationDataset(store, "train", [1], max_frames=4, seed=1)) == 4
    with pytest.raises(StoreError, match="not in the store"):
        SegmentationDataset(store, "train", rgm_offsets=[5])
    np.testing.assert_array_equal(segment_inputs(grids, [3, 1])[4], x)


def test_augmentation_transforms_input_label_and_mask_alike(store):
    plain = SegmentationDataset(store, "train", [1, 2])
    augmented = SegmentationDataset(store, "train", [1, 2], augment=True)
    seen = set()
    for seed in range(12):
        torch.manual_seed(seed)
        item = augmented[seed % len(augmented)]
        raw = plain[seed % len(plain)]
        matches = [
            (k, m)
            for k, m in itertools.product(range(4), (False, True))
            if np.array_equal(
                square_symmetry([raw["input"].numpy()], k, m)[0], item["input"].numpy()
            )
        ]
        assert len(matches) == 1  # the pattern has no symmetry, so the transform is identified
        k, m = matches[0]
        seen.add((k, m))
        target, valid = square_symmetry([raw["target"].numpy(), raw["valid"].numpy()], k, m)
        np.testing.assert_array_equal(item["target"].numpy(), target)
        np.testing.assert_array_equal(item["valid"].numpy(), valid)
    assert len(seen) >= 4


def test_datamodule_class_weights(store):
    dm = SegmenterDataModule(store, [1], batch_size=4)
    counts = dm.dataset("train").class_counts()
    assert counts[1] > 0 and counts[0] > counts[1]
    assert dm.class_weights() == pytest.approx(inverse_frequency_weights(counts).tolist())
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["input"].shape == (4, 5, 32, 32)


# ----------------------------------------------------------------------------- baseline


def test_rgm_threshold_masks_with_dilation():
    sgm = np.full((5, 5), Cell.FREE, np.uint8)
    sgm[0, 0] = sgm[2, 3] = sgm[4, 4] = Cell.OCCUPIED
    rgm = np.zeros((2, 5, 5), np.uint8)
    rgm[0, 2, 2] = 1  # next to the occupied (2, 3)
    rgm[1, 0, 0] = 1
    mask = rgm_threshold_masks(sgm, rgm)
    assert mask.sum() == 1 and mask[0, 0]
    dilated = rgm_threshold_masks(sgm, rgm, dilation=1)
    assert dilated.sum() == 2 and dilated[0, 0] and dilated[2, 3]
    grown = dilate(np.pad(np.ones((1, 1), bool), 2), 1)
    assert grown.sum() == 9 and grown[1:4, 1:4].all()


def test_threshold_baseline_metrics_on_the_synthetic_store(store):
    result = threshold_baseline_metrics(store, "val", [1])
    assert result["iou_dynamic"] == pytest.approx(1.0)  # the store is built so RGM explains motion
    assert result["iou_dynamic_all_cells"] == pytest.approx(1.0)
    assert set(result) == set(METRIC_NAMES) | {f"{n}_all_cells" for n in METRIC_NAMES}


# ----------------------------------------------------------------------------- training


def _trainer(**kwargs) -> L.Trainer:
    options = dict(
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    options.update(kwargs)
    return L.Trainer(**options)


class _LossHistory(L.Callback):
    def __init__(self):
        self.losses = []

    def on_train_epoch_end(self, trainer, module):
        self.losses.append(float(trainer.callback_metrics["train/loss_epoch"]))


def test_overfits_a_few_frames(store):
    L.seed_everything(0, workers=True)
    dm = SegmenterDataModule(store, [1], batch_size=6, augment=False)
    dm.datasets["train"] = SegmentationDataset(store, "train", [1], max_frames=6, seed=0)
    dm.datasets["val"] = dm.datasets["train"]
    module = SegmenterModule(
        in_channels=5,
        width=0.25,
        dropout=0.0,
        class_weights=dm.class_weights(),
        lr=0.05,
        warmup_epochs=0,
        log_figures=False,
    )
    history = _LossHistory()
    trainer = _trainer(
        max_epochs=100, callbacks=[history], check_val_every_n_epoch=100, num_sanity_val_steps=0
    )
    trainer.fit(module, dm)
    assert history.losses[-1] < 0.3 * history.losses[0]
    assert trainer.callback_metrics["val/iou_dynamic"] > 0.9
    assert trainer.callback_metrics["val/iou_dynamic_all_cells"] > 0.9

    predictions = trainer.predict(module, DataLoader(dm.datasets["train"], batch_size=6))
    item = dm.datasets["train"][0]
    mask = predictions[0]["mask"][0]
    assert mask.dtype == torch.bool and mask.shape == (32, 32)
    assert not mask[~item["valid"]].any()
    assert (predictions[0]["probability"][0][~item["valid"]] == 0).all()


def test_resume_continues_at_the_right_epoch(store, tmp_path):
    L.seed_everything(0)
    dm = SegmenterDataModule(store, [1], batch_size=4, max_frames_per_split=8)
    module = SegmenterModule(in_channels=5, width=0.125, log_figures=False, channels_last=True)
    trainer = _trainer(max_epochs=2, limit_val_batches=1)
    trainer.fit(module, dm)
    steps_per_epoch = 2  # 2 segments x 5 frames with an RGM at offset 1, capped at 8; batch 4
    assert module.steps_per_epoch == steps_per_epoch
    assert trainer.global_step == 2 * steps_per_epoch
    checkpoint = tmp_path / "epoch2.ckpt"
    trainer.save_checkpoint(checkpoint)
    lr_before = trainer.optimizers[0].param_groups[0]["lr"]

    resumed_module = SegmenterModule(
        in_channels=5, width=0.125, log_figures=False, channels_last=True
    )
    resumed = _trainer(max_epochs=3, limit_val_batches=1)
    starts = []

    class _Start(L.Callback):
        def on_train_epoch_start(self, trainer, module):
            starts.append(
                (
                    trainer.current_epoch,
                    trainer.global_step,
                    trainer.optimizers[0].param_groups[0]["lr"],
                )
            )

    resumed.callbacks.append(_Start())
    resumed.fit(resumed_module, dm, ckpt_path=checkpoint)
    assert starts[0][:2] == (2, 2 * steps_per_epoch)
    assert starts[0][2] == pytest.approx(lr_before)
    assert resumed.current_epoch == 3 and resumed.global_step == 3 * steps_per_epoch
    scheduler = resumed.lr_scheduler_configs[0].scheduler
    assert scheduler.last_epoch == 3 * steps_per_epoch
    expected_lr = 0.01 * WarmupExponential(steps_per_epoch, 1, 0.99)(3 * steps_per_epoch)
    assert resumed.optimizers[0].param_groups[0]["lr"] == pytest.approx(expected_lr)


def _ddp_items(store: Path) -> list[dict]:
    dataset = SegmentationDataset(store, "train", [1], max_frames=8, seed=0)
    return [dataset[i] for i in range(8)]


class _FrozenBatchNorm(SegmenterModule):
    """BatchNorm layers stay in eval mode (running statistics, here their initial 0 / 1), so
    every image is processed independently of the others in its batch."""

    def on_train_epoch_start(self):
        for module in self.modules():
            if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                module.eval()


def _ddp_module() -> SegmenterModule:
    torch.manual_seed(123)
    return _FrozenBatchNorm(
        in_channels=5,
        width=0.125,
        dropout=0.0,
        class_weights=[1.0, 5.0],
        lr=0.01,
        warmup_epochs=0,
        per_image_loss=True,
        log_figures=False,
    )


def test_ddp_two_processes_match_one_process(store):
    """Two gloo processes with batch 2 each == one process with batch 4.

    Equality needs: the same initial weights (seeded; DDP also broadcasts rank 0's), no dropout,
    no augmentation, the same samples per step (no shuffle: rank r gets items r, r + 2, ...,
    so step s covers items 4s..4s+3 in both runs), a loss that is a mean over images
    (``per_image_loss``: DDP averages the ranks' gradients, which equals the gradient of the
    mean over all 4 images only when each rank's loss is a mean over its images), and
    BatchNorm that does not mix images: batch statistics over 2 images differ from those over
    4. ``sync_batchnorm=True`` would fix that on GPUs, but PyTorch's SyncBatchNorm refuses CPU
    modules, so here BatchNorm is frozen (eval mode). What is left is float summation order,
    hence the tolerance (relative to the size of the update).
    """
    items = _ddp_items(store)
    loader = DataLoader(items, batch_size=4, shuffle=False)
    L.seed_everything(7)
    single = _ddp_module()
    _trainer(max_epochs=2, num_sanity_val_steps=0).fit(single, loader, loader)
    single_metrics = dict(single.trainer.callback_metrics)

    L.seed_everything(7)
    ddp = _ddp_module()
    trainer = _trainer(max_epochs=2, num_sanity_val_steps=0, devices=2, strategy="ddp_spawn")
    trainer.fit(
        ddp,
        DataLoader(items, batch_size=2, shuffle=False),
        DataLoader(items, batch_size=2, shuffle=False),
    )

    initial, single_state, ddp_state = (
        _ddp_module().state_dict(),
        single.state_dict(),
        ddp.state_dict(),
    )
    names = [n for n, v in single_state.items() if v.is_floating_point()]
    update = torch.cat([(single_state[n] - initial[n]).flatten() for n in names]).norm()
    mismatch = torch.cat([(ddp_state[n] - single_state[n]).flatten() for n in names]).norm()
    assert update > 1e-2  # it did train
    assert mismatch < 1e-3 * update, (float(mismatch), float(update))  # measured: 1e-4
    for name in (
        "val/loss",
        "val/iou_dynamic",
        "val/iou_mean",
        "val/precision_dynamic",
        "train/loss_epoch",
    ):
        assert float(trainer.callback_metrics[name]) == pytest.approx(
            float(single_metrics[name]), abs=1e-5
        ), name


def test_figures_and_metrics_go_to_mlflow(store, tmp_path):
    from lightning.pytorch.loggers import MLFlowLogger
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    logger = MLFlowLogger(
        experiment_name="segmenter-test",
        tracking_uri=uri,
        artifact_location=(tmp_path / "artifacts").as_uri(),
    )
    dm = SegmenterDataModule(store, [1, 2], batch_size=4, max_frames_per_split=4)
    module = SegmenterModule(in_channels=6, width=0.125)
    trainer = _trainer(max_epochs=1, logger=logger, num_sanity_val_steps=0)
    trainer.fit(module, dm)
    trainer.test(module, dm, verbose=False)
    client = MlflowClient(uri)
    artifacts = [a.path for a in client.list_artifacts(logger.run_id, "segmentation")]
    assert artifacts == ["segmentation/val_epoch_000.png"]
    logged = client.get_run(logger.run_id).data.metrics
    assert {"val/iou_dynamic", "test/iou_dynamic_all_cells", "train/loss_epoch"} <= set(logged)


def test_best_threshold_maximises_dynamic_iou_on_a_known_example():
    """Dynamic cells at probability 0.9, 0.8, 0.3, static ones at 0.7, 0.2, 0.1; a cell is
    dynamic where p > t. IoU by t: [0.8, 0.9) 1/3; [0.7, 0.8) 2/3; [0.3, 0.7) 2/4;
    [0.2, 0.3) 3/4 (the best); [0.1, 0.2) 3/5."""
    from dynocc.metrics.segmentation import best_threshold

    probability = np.array([0.9, 0.8, 0.3, 0.7, 0.2, 0.1, 0.95])
    target = np.array([1, 1, 1, 0, 0, 0, 1], bool)
    valid = np.array([1, 1, 1, 1, 1, 1, 0], bool)  # the last cell is not occupied: ignored
    threshold, iou = best_threshold(probability, target, valid, bins=100)
    assert iou == pytest.approx(3 / 4)
    assert 0.2 <= threshold < 0.3
    assert best_threshold(probability, np.zeros(7, bool)) == (0.5, 0.0)


def test_decision_threshold_sets_predicted_masks():
    from dynocc.lit.segmenter import SegmenterModule

    torch.manual_seed(0)
    strict = SegmenterModule(
        in_channels=5, width=0.125, decision_threshold=0.99, log_figures=False
    ).eval()
    loose = SegmenterModule(
        in_channels=5, width=0.125, decision_threshold=0.01, log_figures=False
    ).eval()
    loose.load_state_dict(strict.state_dict())
    inputs = torch.zeros(1, 5, 32, 32)
    inputs[:, 2] = 1.0  # every cell occupied
    with torch.no_grad():
        a, b = strict.predict_step(inputs, 0), loose.predict_step(inputs, 0)
    assert torch.equal(a["probability"], b["probability"])
    assert torch.equal(a["mask"], a["probability"] > 0.99) and torch.equal(
        b["mask"], b["probability"] > 0.01
    )
    with pytest.raises(ValueError, match="decision_threshold"):
        SegmenterModule(in_channels=5, decision_threshold=1.0)
