"""The stage functions end to end on a tiny configuration, through Hydra's compose API."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from dynocc.config.compose import compose_conf
from dynocc.data import archive
from dynocc.grids import Cell
from dynocc.stages import preprocess, simulate
from dynocc.store import grids as store
from dynocc.tracking import tracking_uri


@pytest.fixture
def simulated(workdir, tiny_sim_overrides):
    cfg = compose_conf(tiny_sim_overrides)
    metrics = simulate.run(cfg)
    return cfg, metrics


def test_simulate_writes_archives_metrics_figure_and_mlflow_run(simulated, workdir):
    cfg, metrics = simulated
    manifest = json.loads((workdir / "data/sim/manifest.json").read_text())
    assert [s["frames"] for s in manifest["segments"]] == [3, 3]
    assert metrics["frames"] == 6 and metrics["points_per_sweep"] > 100
    assert 0.05 < metrics["ground_point_fraction"] < 0.95
    assert json.loads((workdir / "metrics/simulate.json").read_text()) == metrics
    assert (workdir / "plots/simulate/sweep.png").stat().st_size > 10_000
    client = MlflowClient(tracking_uri(workdir))
    runs = client.search_runs([client.get_experiment_by_name("dynocc").experiment_id])
    assert [r.info.run_name for r in runs] == ["simulate"]
    assert runs[0].data.params["data.sim.lidar.num_beams"] == "16"
    assert runs[0].data.metrics["frames"] == 6


def test_simulate_is_resumable_and_deterministic(simulated, workdir):
    cfg, _ = simulated
    path = workdir / "data/sim/segments/sim_s0_000.npz"
    first = [f.points.copy() for f in archive.read_segment(path)]
    mtime = path.stat().st_mtime_ns
    again = simulate.run(cfg)
    assert path.stat().st_mtime_ns == mtime, "a complete segment must not be simulated again"
    assert again["segments_simulated_now"] == 0
    path.unlink()
    simulate.run(cfg)
    for a, b in zip(first, archive.read_segment(path)):
        np.testing.assert_array_equal(a, b.points)


def test_preprocess_writes_store_manifest_metrics_and_figures(simulated, workdir):
    cfg, _ = simulated
    metrics = preprocess.run(cfg)
    manifest = store.read_manifest(workdir / "data/grids/manifest.json")
    assert sorted(manifest["splits"]) == ["test", "train", "val"]
    assert sum(len(v) for v in manifest["splits"].values()) == 2
    grids = store.read_segment_grids(workdir / "data/grids" / manifest["segments"][0]["file"])
    assert grids.sgm.shape == (3, 128, 128) and grids.eogm.shape == (3, 2, 128, 128)
    assert grids.rgm.shape == (3, 3, 128, 128)
    assert not grids.rgm_valid[:, 2].any(), "offset 5 has no predecessor in a 3-frame segment"
    masses = grids.eogm.astype(np.float64)
    assert masses.min() >= 0 and (masses.sum(axis=1) <= 1).all()
    assert (grids.sgm == Cell.OCCUPIED).any() and (grids.sgm == Cell.FREE).any()
    assert (
        metrics["frames"] == 6
        and metrics["ground_precision"] > 0.9
        and metrics["ground_recall"] > 0.9
    )
    assert set(metrics["ms_per_frame"]) == {"ground", "sgm", "dynamic", "rgm", "eogm"}
    assert any((workdir / "plots/preprocess").glob("*.png"))


SEGMENTER_TINY = [
    "segmenter.width=0.125",
    "segmenter.max_epochs=1",
    "segmenter.batch_size=2",
    "segmenter.rgm_offsets=[1]",
    "segmenter.max_frames_per_split=4",
    "trainer.num_threads=1",
]


def test_segmenter_masks_and_ablation_stages(simulated, workdir, tiny_sim_overrides):
    from dynocc.stages import generate_masks, segmenter_ablation, train_segmenter
    from dynocc.store.masks import read_masks

    base = [
        *tiny_sim_overrides,
        *SEGMENTER_TINY,
        "data.sim.num_segments=3",
        "data.sim.frames_per_segment=4",
        "segmenter_ablation.max_epochs=1",
        "segmenter_ablation.max_frames_per_split=4",
    ]
    cfg = compose_conf(base)
    simulate.run(cfg)
    preprocess.run(cfg)
    result = train_segmenter.run(cfg)
    for key in ("iou_static", "iou_dynamic", "iou_mean", "precision_dynamic", "recall_dynamic"):
        assert 0.0 <= result[key] <= 1.0
        assert key in result["rgm_threshold"]
    assert (workdir / "models/segmenter/best.ckpt").exists()
    assert json.loads((workdir / "metrics/segmenter.json").read_text())["variant"] == "main"

    masks = generate_masks.run(cfg)
    manifest = store.read_manifest(workdir / "data/grids/manifest.json")
    for entry in manifest["segments"]:
        predicted, probability = read_masks(
            workdir / "data/masks/segments" / f"{entry['name']}.npz"
        )
        grids = store.read_segment_grids(workdir / "data/grids" / entry["file"])
        assert predicted.shape == grids.dynamic_mask.shape == probability.shape
        assert not predicted[grids.sgm != Cell.OCCUPIED].any(), "only occupied cells can be dynamic"
    assert set(masks) <= {"train", "val", "test"} and "iou_dynamic" in next(iter(masks.values()))

    for variant, offsets in (("none", "[]"), ("k1", "[1]")):
        train_segmenter.run(
            compose_conf(
                [
                    *base,
                    f"segmenter.rgm_offsets={offsets}",
                    f"segmenter.variant={variant}",
                    "segmenter.ablation_group=rgm_offsets",
                    f"segmenter.checkpoint_dir=models/segmenter_ablation/{variant}",
                    f"segmenter.metrics_path=metrics/segmenter_ablation/{variant}.json",
                ]
            )
        )
    table = segmenter_ablation.run(cfg)
    assert list(table) == ["none", "k1"]
    assert (workdir / "plots/segmenter_ablation.png").exists()
    client = MlflowClient(tracking_uri(workdir))
    runs = client.search_runs([client.get_experiment_by_name("dynocc").experiment_id])
    parents = {
        r.data.tags.get("mlflow.parentRunId")
        for r in runs
        if r.info.run_name != "ablation:rgm_offsets" and r.data.tags.get("dynocc.ablation")
    }
    named = {r.info.run_id: r.info.run_name for r in runs}
    assert len(parents) == 1 and named[parents.pop()] == "ablation:rgm_offsets"

    # The calibrated decision threshold travels in the checkpoint to generate_masks.
    saved = json.loads((workdir / "metrics/segmenter.json").read_text())
    assert 0.0 < saved["decision_threshold"] < 1.0 and set(saved["argmax"]) >= {"iou_dynamic"}
    from dynocc.lit.segmenter import SegmenterModule

    loaded = SegmenterModule.load_from_checkpoint(
        workdir / "models/segmenter/best.ckpt", weights_only=False
    )
    assert loaded.hparams.decision_threshold == pytest.approx(saved["decision_threshold"], abs=1e-4)

    _check_predictor_stage(workdir, base)


PREDICTOR_TINY = [
    "predictor.window=4",
    "predictor.observed=2",
    "predictor.batch_size=1",
    "predictor.require_dynamic=false",
    "predictor.train_crop_cells=32",
    "predictor.max_windows=2",
    "predictor.max_eval_windows=2",
    "predictor.mode1.max_epochs=1",
    "predictor.mode2.max_epochs=1",
    "predictor.networks.double_prong={static_stack: [2, 4], dynamic_stack: [2, 4]}",
    "predictor.networks.prednet={stack_sizes: [2, 4]}",
]


def _check_predictor_stage(workdir, base):
    """train_predictor on the store and masks of the segmenter test: both modes' checkpoints,
    metrics, mode 2 initialised from mode 1, one MLflow parent for the models of a run."""
    import torch

    from dynocc.stages import train_predictor

    results = {}
    for name, model, mask in (
        ("double_prong_predicted", "double_prong", "predicted"),
        ("prednet", "prednet", "none"),
    ):
        cfg = compose_conf(
            [
                *base,
                *PREDICTOR_TINY,
                f"predictor.model={model}",
                f"predictor.mask_source={mask}",
                f"predictor.name={name}",
            ]
        )
        results[name] = train_predictor.run(cfg)
        folder = workdir / "models/predictor" / name
        mode1 = torch.load(folder / "mode1.ckpt", weights_only=False)
        mode2 = torch.load(folder / "mode2.ckpt", weights_only=False)
        assert (mode1["hyper_parameters"]["mode"], mode2["hyper_parameters"]["mode"]) == (1, 2)
        assert mode2["hyper_parameters"]["lr"] == pytest.approx(
            mode1["hyper_parameters"]["lr"] / 10
        )
        # Mode 2 starts from the mode-1 weights: after two Adam steps of lr 1e-4 every weight
        # is within 2e-4 + eps of them (a fresh initialisation is off by O(0.1)).
        drift = max(
            (mode2["state_dict"][k] - v).abs().max().item() for k, v in mode1["state_dict"].items()
        )
        assert drift < 5e-4
        saved = json.loads((workdir / "metrics/predictor" / f"{name}.json").read_text())
        assert saved["parameters"] == mode1["parameter_count"] > 0
        for mode in ("mode1", "mode2"):
            assert saved[mode]["test_mse"] >= 0 and saved[mode]["test_dynamic_mse"] >= 0
            assert saved[mode]["val_mse"] >= 0
    assert results["double_prong_predicted"]["mask_source"] == "predicted"
    assert results["prednet"]["mask_source"] is None

    client = MlflowClient(tracking_uri(workdir))
    runs = client.search_runs([client.get_experiment_by_name("dynocc").experiment_id])
    children = [r for r in runs if r.info.run_name.startswith("train_predictor[")]
    assert len(children) == 2
    parents = {r.data.tags.get("mlflow.parentRunId") for r in children}
    assert (
        len(parents) == 1
        and {r.info.run_id: r.info.run_name for r in runs}[parents.pop()] == "predictors"
    )
    keys = set(children[0].data.metrics)
    assert {"mode1-train/loss_epoch", "mode2-train/loss_epoch", "mode1-val/mse"} <= keys, keys

    _check_evaluate_stage(
        workdir, [*base, *PREDICTOR_TINY, "evaluate.models=[double_prong_predicted,prednet]"]
    )


EVAL_FIELDS = {
    "params_m",
    "mse",
    "mse_se",
    "dynamic_mse",
    "dynamic_mse_se",
    "image_similarity",
    "image_similarity_se",
    "latency_ms",
}


def _check_evaluate_stage(workdir, overrides):
    from dynocc.stages import evaluate

    results = evaluate.run(compose_conf(overrides))
    saved = json.loads((workdir / "metrics/eval.json").read_text())
    assert list(saved) == [
        "double_prong_predicted",
        "prednet",
        "last_frame",
        "ego_compensated_last_frame",
    ]
    for name, row in saved.items():
        assert EVAL_FIELDS <= set(row), (name, row)
        assert row["mse"] >= 0 and row["image_similarity"] >= 0 and row["latency_ms"] > 0
    assert saved["last_frame"]["params_m"] == 0 and saved["prednet"]["params_m"] > 0
    assert results == saved
    curves = json.loads((workdir / "plots/eval_by_horizon.json").read_text())
    steps = 2  # window 4, observed 2
    assert len(curves) == 4 * steps
    assert {tuple(sorted(r)) for r in curves} == {
        ("dynamic_mse", "image_similarity", "model", "mse", "seconds", "step")
    }
    assert [r["seconds"] for r in curves[:steps]] == [0.1, 0.2]
    wide = json.loads((workdir / "plots/eval_by_horizon/mse.json").read_text())
    first = next(r for r in curves if r["model"] == "prednet" and r["step"] == 1)
    assert wide[0]["step"] == 1 and wide[0]["prednet"] == first["mse"]
    report = (workdir / "reports/results.md").read_text()
    for text in (
        "| model | params (M) |",
        "PredNet",
        "last frame (no motion)",
        "**",
        "The paper's table",
        "qualitative.png",
        "eval_by_horizon.png",
        "Static / dynamic segmentation",
    ):
        assert text in report, text
    assert (workdir / "reports/figures/qualitative.png").stat().st_size > 1000
    assert (workdir / "plots/eval_by_horizon.png").stat().st_size > 1000


def test_readme_results_block_is_replaced_with_the_report():
    from dynocc.report import README_BEGIN, README_END, readme_with_results

    readme = f"# x\n\nintro\n\n## Results\n{README_BEGIN}\nold\n{README_END}\n\n## Next\n"
    report = "# dynocc results\n\ntext\n\n## Occupancy prediction\n\n![curves](../plots/a.png)\n![q](figures/q.png)\n"
    out = readme_with_results(readme, report, "reports")
    assert "old" not in out and "### Occupancy prediction" in out and "dynocc results" not in out
    assert "![curves](plots/a.png)" in out and "![q](reports/figures/q.png)" in out
    assert out.startswith("# x\n\nintro") and out.endswith(f"{README_END}\n\n## Next\n")
    assert readme_with_results(out, report, "reports") == out  # idempotent
    with pytest.raises(ValueError, match="results:begin"):
        readme_with_results("# no block\n", report)
