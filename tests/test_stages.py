"""The stage functions end to end on the tiny configuration (``conf/experiment/tiny.yaml``),
through Hydra's compose API.

The pipeline runs once per module, a stage per fixture, in one scratch checkout; each test
checks one stage's outputs, so a failure names the stage that broke. Values from seeded,
deterministic stages are pinned (a change of them is a change of behaviour to explain).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from manual_examples import code_block, scratch_plugin
from mlflow.tracking import MlflowClient
from scratch import enter_scratch_checkout

from dynocc.baselines import BASELINE_KINDS
from dynocc.config.compose import compose_conf
from dynocc.data import archive
from dynocc.grids import Cell
from dynocc.mlflow_runs import tracking_uri
from dynocc.stages import preprocess, simulate
from dynocc.store import grids as store

TINY = ["experiment=tiny"]
# The tiny experiment's store: 3 segments of 7 frames, RGM offsets 1, 2, 5.
SEGMENTS, FRAMES = 3, 7


@pytest.fixture(scope="module")
def checkout(tmp_path_factory):
    """A scratch folder that stands in for a checkout (it holds a dvc.yaml), as the working
    directory of every test of this module, with its own MLflow store."""
    with pytest.MonkeyPatch.context() as patch:
        yield enter_scratch_checkout(tmp_path_factory.mktemp("checkout"), patch)


def runs(checkout, name_prefix: str = "") -> list:
    client = MlflowClient(tracking_uri(checkout))
    found = client.search_runs([client.get_experiment_by_name("dynocc").experiment_id])
    return [r for r in found if r.info.run_name.startswith(name_prefix)]


@pytest.fixture(scope="module")
def simulated(checkout):
    return simulate.run(compose_conf(TINY))


@pytest.fixture(scope="module")
def preprocessed(simulated):
    return preprocess.run(compose_conf(TINY))


@pytest.fixture(scope="module")
def segmenter(preprocessed):
    from dynocc.stages import train_segmenter

    return train_segmenter.run(compose_conf(TINY))


@pytest.fixture(scope="module")
def masks(segmenter):
    from dynocc.stages import generate_masks

    return generate_masks.run(compose_conf(TINY))


ABLATION = (("none", "[]"), ("k1", "[1]"))


@pytest.fixture(scope="module")
def ablation(preprocessed):
    """Two variants as dvc.yaml's train_segmenter_ablation runs them, then the table."""
    from dynocc.stages import segmenter_ablation, train_segmenter

    cfg = compose_conf(TINY)
    for variant, offsets in ABLATION:
        train_segmenter.run(
            compose_conf(
                [
                    *TINY,
                    f"segmenter.rgm_offsets={offsets}",
                    f"segmenter.variant={variant}",
                    "segmenter.ablation_group=rgm_offsets",
                    f"segmenter.max_epochs={cfg.segmenter_ablation.max_epochs}",
                    f"segmenter.max_frames_per_split={cfg.segmenter_ablation.max_frames_per_split}",
                    f"segmenter.width={cfg.segmenter_ablation.width}",
                    f"segmenter.lr={cfg.segmenter_ablation.lr}",
                    f"segmenter.select_on={cfg.segmenter_ablation.select_on}",
                    f"segmenter.checkpoint_dir=models/segmenter_ablation/{variant}",
                    f"segmenter.metrics_path=metrics/segmenter_ablation/{variant}.json",
                ]
            )
        )
    return segmenter_ablation.run(cfg)


PREDICTORS = (
    ("double_prong_predicted", "double_prong", "predicted", "implicit"),
    ("prednet", "prednet", "none", "implicit"),
    ("prednet_ego", "prednet", "none", "compensated"),
)


@pytest.fixture(scope="module")
def predictors(masks):
    from dynocc.stages import train_predictor

    return {
        name: train_predictor.run(
            compose_conf(
                [
                    *TINY,
                    f"predictor.family={model}",
                    f"predictor.mask_source={mask}",
                    f"predictor.name={name}",
                    f"predictor.ego_motion={ego_motion}",
                ]
            )
        )
        for name, model, mask, ego_motion in PREDICTORS
    }


@pytest.fixture(scope="module")
def evaluated(predictors, segmenter, ablation):
    from dynocc.stages import evaluate

    return evaluate.run(
        compose_conf([*TINY, "evaluate.models=[double_prong_predicted,prednet,prednet_ego]"])
    )


# ----------------------------------------------------------------------------- simulate


def test_simulate_writes_archives_metrics_figure_and_mlflow_run(simulated, checkout):
    manifest = json.loads((checkout / "data/sim/manifest.json").read_text())
    assert [s["frames"] for s in manifest["segments"]] == [FRAMES] * SEGMENTS
    assert simulated["frames"] == SEGMENTS * FRAMES and simulated["points_per_sweep"] > 100
    assert 0.05 < simulated["ground_point_fraction"] < 0.95
    saved = json.loads((checkout / "metrics/simulate.json").read_text())
    assert saved == {k: v for k, v in simulated.items() if k != "timings"}
    timings = json.loads((checkout / "metrics/timings/simulate.json").read_text())
    assert timings == simulated["timings"] and timings["wall_seconds"] > 0
    assert (checkout / "plots/simulate/sweep.png").stat().st_size > 10_000
    (run,) = runs(checkout, "simulate")
    assert run.data.params["data.sim.lidar.num_beams"] == "16"
    assert run.data.metrics["frames"] == SEGMENTS * FRAMES


def test_simulate_is_resumable_and_deterministic(simulated, checkout):
    cfg = compose_conf(TINY)
    path = checkout / "data/sim/segments/sim_s0_000.npz"
    first = [f.points.copy() for f in archive.read_segment(path)]
    mtime = path.stat().st_mtime_ns
    again = simulate.run(cfg)
    assert path.stat().st_mtime_ns == mtime, "a complete segment must not be simulated again"
    assert again["segments_simulated_now"] == 0
    path.unlink()
    simulate.run(cfg)
    for a, b in zip(first, archive.read_segment(path)):
        np.testing.assert_array_equal(a, b.points)


# ----------------------------------------------------------------------------- preprocess


def test_preprocess_writes_store_manifest_metrics_and_figures(preprocessed, checkout):
    manifest = store.read_manifest(checkout / "data/grids/manifest.json")
    assert sorted(manifest["splits"]) == ["test", "train", "val"]
    assert sum(len(v) for v in manifest["splits"].values()) == SEGMENTS
    grids = store.read_segment_grids(checkout / "data/grids" / manifest["segments"][0]["file"])
    assert grids.sgm.shape == (FRAMES, 128, 128) and grids.eogm.shape == (FRAMES, 2, 128, 128)
    assert grids.rgm.shape == (FRAMES, 3, 128, 128)
    assert grids.rgm_valid[:, 0].tolist() == [False] + [True] * 6, "offset 1 from frame 1 on"
    assert grids.rgm_valid[:, 2].tolist() == [False] * 5 + [True] * 2, "offset 5 from frame 5 on"
    masses = grids.eogm.astype(np.float64)
    assert masses.min() >= 0 and (masses.sum(axis=1) <= 1).all()
    assert (grids.sgm == Cell.OCCUPIED).any() and (grids.sgm == Cell.FREE).any()
    assert preprocessed["frames"] == SEGMENTS * FRAMES
    # Seeded simulation and deterministic ground removal: the tiny run's values.
    assert preprocessed["ground_precision"] == pytest.approx(0.95708, abs=1e-5)
    assert preprocessed["ground_recall"] == pytest.approx(0.99839, abs=1e-5)
    assert set(preprocessed["timings"]["ms_per_frame"]) == {
        "ground",
        "sgm",
        "dynamic",
        "motion",
        "rgm",
        "eogm",
    }
    saved = json.loads((checkout / "metrics/preprocess.json").read_text())
    assert "timings" not in saved and "wall_seconds" not in saved, "timings are not metrics"
    timings = json.loads((checkout / "metrics/timings/preprocess.json").read_text())
    assert set(timings["ms_per_frame"]) == {"ground", "sgm", "dynamic", "motion", "rgm", "eogm"}
    assert any((checkout / "plots/preprocess").glob("*.png"))

    # The free-space options on one segment: every return frees more than obstacles alone,
    # and the occupied cells do not depend on which returns free space.
    compared = preprocessed["free_space_comparison"]["cell_fraction"]
    assert preprocessed["free_space"] == "all_returns"
    assert compared["all_returns"]["occluded"] < compared["nonground_returns"]["occluded"]
    assert compared["all_returns"]["free"] > compared["nonground_returns"]["free"]
    for option in ("nonground_returns", "border_rays"):
        assert compared[option]["occupied"] == compared["all_returns"]["occupied"]
    assert (checkout / "plots/preprocess/free_space.png").stat().st_size > 10_000


# ----------------------------------------------------------------------------- segmenter


SEGMENTATION_KEYS = ("iou_static", "iou_dynamic", "iou_mean", "precision_dynamic", "recall_dynamic")


def test_train_segmenter_writes_checkpoint_and_pinned_metrics(segmenter, checkout):
    from dynocc.lit.segmenter import SegmenterModule

    saved = json.loads((checkout / "metrics/segmenter.json").read_text())
    assert saved == segmenter and saved["variant"] == "main" and saved["rgm_offsets"] == [1]
    assert set(saved["rgm_threshold"]) >= set(SEGMENTATION_KEYS)
    # Seeded and deterministic: these are the tiny run's values.
    assert {k: saved[k] for k in SEGMENTATION_KEYS} == pytest.approx(PINNED_SEGMENTER, abs=2e-5)
    assert {k: saved["rgm_threshold"][k] for k in SEGMENTATION_KEYS} == pytest.approx(
        PINNED_RGM_THRESHOLD, abs=2e-5
    )
    assert saved["parameters"] == PINNED_SEGMENTER_PARAMETERS
    # The decision threshold travels in the checkpoint to generate_masks.
    loaded = SegmenterModule.load_from_checkpoint(
        checkout / "models/segmenter/best.ckpt", weights_only=False
    )
    assert loaded.hparams.decision_threshold == pytest.approx(saved["decision_threshold"], abs=1e-4)


def test_generate_masks_covers_every_frame_and_only_occupied_cells(masks, checkout):
    from dynocc.store.masks import read_masks

    manifest = store.read_manifest(checkout / "data/grids/manifest.json")
    for entry in manifest["segments"]:
        predicted, probability = read_masks(
            checkout / "data/masks/segments" / f"{entry['name']}.npz"
        )
        grids = store.read_segment_grids(checkout / "data/grids" / entry["file"])
        assert predicted.shape == grids.dynamic_mask.shape == probability.shape
        assert not predicted[grids.sgm != Cell.OCCUPIED].any(), "only occupied cells can be dynamic"
    assert set(masks) == {"train", "val", "test"}
    # The one-epoch segmenter marks no cell dynamic; the validation segment has dynamic
    # occupied cells, so its static IoU is the share of static cells among the occupied ones.
    assert masks["val"]["iou_static"] == pytest.approx(0.97562, abs=1e-5)
    assert masks["val"]["iou_static_all_cells"] == pytest.approx(0.99941, abs=1e-5)
    assert masks["val"]["iou_dynamic"] == masks["val"]["recall_dynamic"] == 0.0
    assert json.loads((checkout / "metrics/masks.json").read_text()) == masks


def _checkpoint_monitors(path) -> set[str]:
    """The metrics the ModelCheckpoint callbacks that wrote ``path`` monitor."""
    import torch

    states = torch.load(path, weights_only=False)["callbacks"]
    return {
        state["monitor"]
        for key, state in states.items()
        if key.startswith("ModelCheckpoint") and state.get("monitor")
    }


def test_ablation_variants_share_one_parent_and_make_one_table(ablation, segmenter, checkout):
    assert list(ablation) == [variant for variant, _ in ABLATION]
    assert (checkout / "plots/segmenter_ablation.png").exists()
    everything = runs(checkout)
    children = [
        r
        for r in everything
        if r.data.tags.get("dynocc.ablation") and r.info.run_name != "ablation:rgm_offsets"
    ]
    assert sorted(r.info.run_name for r in children) == [
        "segmenter_ablation",
        *sorted(f"train_segmenter[{v}]" for v, _ in ABLATION),
    ]
    # The variants (under the ablation's budget) and the summary (run with the main
    # budget's config) share one parent: the budget keys are not part of its key.
    parents = {r.data.tags.get("mlflow.parentRunId") for r in children}
    named = {r.info.run_id: r.info.run_name for r in everything}
    assert len(parents) == 1 and named[parents.pop()] == "ablation:rgm_offsets"
    for variant, _ in ABLATION:
        saved = json.loads((checkout / f"metrics/segmenter_ablation/{variant}.json").read_text())
        assert saved["variant"] == variant
        # each variant's checkpoint was picked on the ablation's validation metric (the mean
        # IoU; the main segmenter's is the dynamic IoU)
        path = checkout / f"models/segmenter_ablation/{variant}/best.ckpt"
        assert _checkpoint_monitors(path) == {"val/iou_mean"}
        assert saved["select_on"] == ablation[variant]["select_on"] == "iou_mean"
    assert _checkpoint_monitors(checkout / "models/segmenter/best.ckpt") == {"val/iou_dynamic"}


# ----------------------------------------------------------------------------- predictor


def test_train_predictor_two_modes_checkpoints_and_one_parent(predictors, checkout):
    """Both modes' checkpoints, metrics, mode 2 initialised from mode 1, one MLflow parent
    for the models of a run."""
    import torch

    for name, *_ in PREDICTORS:
        folder = checkout / "models/predictor" / name
        mode1 = torch.load(folder / "mode1.ckpt", weights_only=False)
        mode2 = torch.load(folder / "mode2.ckpt", weights_only=False)
        assert (mode1["hyper_parameters"]["mode"], mode2["hyper_parameters"]["mode"]) == (1, 2)
        # A compensated entry records the vacated footprint's starting masses it estimated
        # from the training windows (the same for both modes); an implicit one has none.
        vacated = mode1["hyper_parameters"]["vacated_masses"]
        assert vacated == mode2["hyper_parameters"]["vacated_masses"]
        if mode1["hyper_parameters"]["ego_motion"] == "compensated":
            assert mode1["hyper_parameters"]["footprint"] == "learned"
            assert len(vacated) == 2 and min(vacated) >= 0 and sum(vacated) <= 1 + 1e-6
        else:
            assert vacated is None
        assert mode2["hyper_parameters"]["lr"] == pytest.approx(
            mode1["hyper_parameters"]["lr"] / 10
        )
        # Mode 2 starts from the mode-1 weights: after two Adam steps of lr 3e-4 every weight
        # is within 6e-4 of them (a fresh initialisation is off by O(0.1)).
        drift = max(
            (mode2["state_dict"][k] - v).abs().max().item() for k, v in mode1["state_dict"].items()
        )
        assert drift < 7e-4
        saved = json.loads((checkout / "metrics/predictor" / f"{name}.json").read_text())
        assert saved == {k: v for k, v in predictors[name].items() if k != "timings"}
        timings = json.loads((checkout / f"metrics/predictor/timings/{name}.json").read_text())
        assert timings == predictors[name]["timings"] and timings["mode1_seconds"] > 0
        assert saved["parameters"] == mode1["parameter_count"] == PINNED_PREDICTOR_PARAMETERS[name]
        for mode in ("mode1", "mode2"):
            assert saved[mode]["test_mse"] == pytest.approx(
                PINNED_PREDICTOR_TEST_MSE[name][mode], abs=1e-5
            )
    assert predictors["double_prong_predicted"]["mask_source"] == "predicted"
    assert predictors["prednet"]["mask_source"] is None, "PredNet reads no mask"

    children = runs(checkout, "train_predictor[")
    assert len(children) == len(PREDICTORS)
    parents = {r.data.tags.get("mlflow.parentRunId") for r in children}
    assert len(parents) == 1
    parent_id = parents.pop()
    (parent,) = [r for r in runs(checkout) if r.info.run_id == parent_id]
    assert parent.info.run_name == "predictors"
    # The parent is finished with its children and names the best one.
    assert parent.info.status == "FINISHED"
    assert parent.data.metrics["summary.children"] == len(PREDICTORS)
    best = min(children, key=lambda r: r.data.metrics["mode2.test_mse"])
    assert parent.data.tags["summary.best_child"] == best.info.run_name
    assert parent.data.metrics["summary.best.mode2.test_mse"] == best.data.metrics["mode2.test_mse"]
    keys = set(children[0].data.metrics)
    assert {"mode1-train/loss_epoch", "mode2-train/loss_epoch", "mode1-val/mse"} <= keys, keys


# ----------------------------------------------------------------------------- evaluate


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
# The motion metrics, null where they do not apply (NaN -> null).
MOTION_METRICS = (
    "moving_soft_iou",
    "moving_mse",
    "occupancy_auc",
    "occupancy_soft_iou",
    "flow_epe",
)  # with a value per step ahead; moving_soft_iou_1s has one at 1.0 s only
MOTION_FIELDS = {f"{m}{se}" for m in (*MOTION_METRICS, "moving_soft_iou_1s") for se in ("", "_se")}
OBJECT_BASELINES = (
    "constant_velocity_objects",
    "constant_velocity_objects_registered",
    "constant_velocity_objects_labelled",
)


def test_evaluate_writes_table_curves_report_and_figures(evaluated, checkout):
    saved = json.loads((checkout / "metrics/eval.json").read_text())
    assert list(saved) == [
        "double_prong_predicted",
        "prednet",
        "prednet_ego",
        "prednet_ego_planned",
        "last_frame",
        "constant_velocity_last_frame",
        "ego_compensated_last_frame",
        "constant_velocity_last_frame_border",
        "ego_compensated_last_frame_border",
        "constant_velocity_last_frame_border_vacated",
        "ego_compensated_last_frame_border_vacated",
        *OBJECT_BASELINES,  # the tiny store is simulated: it has motion labels
    ]
    for name, row in saved.items():
        assert EVAL_FIELDS | MOTION_FIELDS <= set(row), (name, row)
        assert row["latency_ms"] > 0
        if name not in OBJECT_BASELINES:  # no motion of other road users forecast
            assert row["flow_epe"] is None, name
        assert row["moving_soft_iou_1s"] is None  # the windows predict 0.2 s
    assert {name: saved[name]["mse"] for name in PINNED_EVAL_MSE} == pytest.approx(
        PINNED_EVAL_MSE, abs=1e-6
    )
    for name in OBJECT_BASELINES:
        assert saved[name]["params_m"] == 0 and 0 < saved[name]["mse"] < 1, name
    assert saved["last_frame"]["params_m"] == 0 and saved["prednet"]["params_m"] == 0.0029
    assert evaluated == saved
    # The vacated baselines fill the footprint with what the compensated model starts from,
    # and so lie below the border baseline where the ego leaves free cells.
    import torch

    from dynocc.stages.evaluate import vacated_baseline_masses

    ckpt = torch.load(checkout / "models/predictor/prednet_ego/mode2.ckpt", weights_only=False)
    start = ckpt["hyper_parameters"]["vacated_masses"]
    assert vacated_baseline_masses(compose_conf(TINY)) == tuple(start)
    assert start[1] > 0.5  # mostly free
    for move in ("constant_velocity", "ego_compensated"):
        assert (
            saved[f"{move}_last_frame_border_vacated"]["mse"]
            < saved[f"{move}_last_frame_border"]["mse"]
        )
    # The headline: the configured columns of the rows this run has (no compensated double
    # prong in the tiny table) with a value (no moving soft-IoU at 1 s: null), and the
    # segmenter's dynamic IoU.
    headline = json.loads((checkout / "metrics/headline.json").read_text())
    segmenter = json.loads((checkout / "metrics/segmenter.json").read_text())
    assert headline == {
        "mse": {
            "cv_border": saved["constant_velocity_last_frame_border"]["mse"],
            "cv_vacated": saved["constant_velocity_last_frame_border_vacated"]["mse"],
            "cv_last": saved["constant_velocity_last_frame"]["mse"],
            "last": saved["last_frame"]["mse"],
        },
        "is": {
            "cv_border": saved["constant_velocity_last_frame_border"]["image_similarity"],
            "cv_vacated": saved["constant_velocity_last_frame_border_vacated"]["image_similarity"],
            "cv_last": saved["constant_velocity_last_frame"]["image_similarity"],
        },
        "seg_iou_dyn": segmenter["iou_dynamic"],
    }
    # One compensated model, two pose sources: the same weights, different rows; the residual
    # head adds 2 x 4 x 9 + 2 = 74 parameters to PredNet's.
    assert saved["prednet_ego"]["mse"] != saved["prednet_ego_planned"]["mse"]
    assert saved["prednet_ego"]["params_m"] == saved["prednet_ego_planned"]["params_m"]
    assert saved["prednet_ego"]["params_m"] == round((2806 + 74) / 1e6, 4)
    curves = json.loads((checkout / "plots/eval_by_horizon.json").read_text())
    steps = 2  # window 4, observed 2
    assert len(curves) == len(saved) * steps
    assert {tuple(sorted(r)) for r in curves} == {
        tuple(
            sorted(
                (
                    "dynamic_mse",
                    "image_similarity",
                    "model",
                    "mse",
                    "seconds",
                    "step",
                    *MOTION_METRICS,
                )
            )
        )
    }
    assert [r["seconds"] for r in curves[:steps]] == [0.1, 0.2]
    wide = json.loads((checkout / "plots/eval_by_horizon/mse.json").read_text())
    first = next(r for r in curves if r["model"] == "prednet" and r["step"] == 1)
    assert wide[0]["step"] == 1 and wide[0]["prednet"] == first["mse"]
    report = (checkout / "reports/results.md").read_text()
    for text in (
        "| model | params (M) |",
        "PredNet",
        "last frame (no motion)",
        "**",
        "The paper's table",
        "qualitative.png",
        "eval_by_horizon.png",
        "figures/mse_vs_is.png",
        "figures/window.gif",
        "Static / dynamic segmentation",
        "## Motion",
        "| model | moving soft-IoU 0.5 s | moving soft-IoU 1.0 s | moving soft-IoU 1.5 s |",
        "The moving soft-IoU at 0.5, 1.0, 1.5 s is n/a: the windows predict 2 steps (0.2 s).",
        "Flow EPE is n/a for the rows that forecast no motion of other road users",
        "eval_by_horizon_motion.png",
    ):
        assert text in report, text
    assert "| model | baseline | result |" not in report  # the scatter plot says it
    from PIL import Image

    for figure in ("qualitative.png", "mse_vs_is.png"):
        with Image.open(checkout / "reports/figures" / figure) as image:
            assert image.size[0] <= 1800 and image.size[1] <= 1400, (figure, image.size)
    # The animated window (5 observed + 2 predicted frames here; the GIF writer merges
    # identical neighbours), with the ground truth, the paper's method and the best
    # baseline side by side.
    with Image.open(checkout / "reports/figures/window.gif") as animation:
        assert 2 <= animation.n_frames <= 7 and animation.size[0] > 2 * animation.size[1]
    assert (checkout / "plots/eval_by_horizon.png").stat().st_size > 1000
    assert (checkout / "plots/eval_by_horizon_motion.png").stat().st_size > 1000


# ----------------------------------------------------------------------------- a plug-in


@pytest.fixture
def plugin_package(tmp_path, monkeypatch):
    """The manual's example family, as ``src/dynocc/lit/families/persistence.py`` would be."""
    code = code_block("extending.md", "A model")
    registered = [("family", "persistence"), ("predictor_network", "persistence_net")]
    with scratch_plugin(tmp_path, monkeypatch, "family", "persistence", code, registered) as pkg:
        yield pkg


def test_a_family_from_the_manual_trains_and_evaluates_as_one_new_file(
    plugin_package, masks, checkout
):
    """The manual's example family, one new file found by the registry, runs through
    train_predictor and evaluate on the tiny configuration with only its config added."""
    from dynocc.lit.families import family_names, reads_masks
    from dynocc.stages import evaluate, train_predictor

    assert "persistence" in family_names() and not reads_masks("persistence")
    overrides = [
        *TINY,
        "+predictor.networks.persistence={hidden: 4}",
        "+predictors.persistence={family: persistence, mask_source: none, ego_motion: implicit}",
    ]
    result = train_predictor.run(
        compose_conf([*overrides, "predictor.family=persistence", "predictor.name=persistence"])
    )
    assert result["family"] == "persistence" and result["mask_source"] is None
    head = 2 * 4 * 9 + 2  # the residual output (predictor.output: residual)
    assert result["parameters"] == (2 * 4 * 9 + 4) + (4 * 2 * 9 + 2) + head, "3x3 2-4-2"
    assert (checkout / "models/predictor/persistence/mode2.ckpt").exists()
    table = evaluate.run(compose_conf([*overrides, "evaluate.models=[persistence]"]))
    assert list(table) == ["persistence", *BASELINE_KINDS]
    # The same test window as train_predictor's own test of the mode-2 checkpoint.
    assert table["persistence"]["mse"] == pytest.approx(result["mode2"]["test_mse"], abs=1e-6)


def test_families_are_checked_against_the_registry(masks):
    from dynocc.errors import ConfigError
    from dynocc.stages import train_predictor

    with pytest.raises(ConfigError, match="predictors.prednet_ego.mask_source must be 'none'"):
        train_predictor.run(compose_conf([*TINY, "predictors.prednet_ego.mask_source=gt"]))
    with pytest.raises(ConfigError, match="predictor.family must be one of"):
        train_predictor.run(compose_conf([*TINY, "predictor.family=nonesuch"]))


def _crafted_copy(real: Path, target: Path, marker: Path) -> Path:
    """``real``'s checkpoint carrying a payload that runs ``touch marker`` when unpickled."""
    import torch
    from test_faults import craft

    target.parent.mkdir(parents=True, exist_ok=True)
    craft(target, marker, torch.load(real, map_location="cpu", weights_only=True))
    return target


def test_every_stage_refuses_a_crafted_checkpoint_with_exit_3(evaluated, checkout, capsys):
    """A checkpoint that carries code is refused by each stage that reads one (masks,
    evaluate, the mode-2 start from mode 1, a segmenter resume): one line, exit status 3,
    and the payload never runs. Nothing of the pipeline's outputs is touched."""
    from dynocc.lit.predictor import PredictorModule
    from dynocc.stages import evaluate, generate_masks, hydra_entry, train_segmenter

    marker = checkout / "payload-ran"
    evil = checkout / "evil"
    masks_ckpt = _crafted_copy(
        checkout / "models/segmenter/best.ckpt", evil / "segmenter.ckpt", marker
    )
    _crafted_copy(
        checkout / "models/predictor/prednet/mode2.ckpt", evil / "prednet/mode2.ckpt", marker
    )
    resume_dir = evil / "resume"
    _crafted_copy(checkout / "models/segmenter/last.ckpt", resume_dir / "last.ckpt", marker)
    before = {p: p.stat().st_mtime_ns for p in (checkout / "models").rglob("*") if p.is_file()}
    stages = {
        "generate_masks": (
            generate_masks.run,
            [f"masks.checkpoint={masks_ckpt}", f"masks.out_dir={evil}/masks"],
        ),
        "evaluate": (
            evaluate.run,
            ["evaluate.models=[prednet]", f"evaluate.checkpoint_root={evil}"],
        ),
        "train_segmenter --resume": (
            train_segmenter.run,
            [
                "segmenter.resume=true",
                f"segmenter.checkpoint_dir={resume_dir}",
                f"segmenter.metrics_path={evil}/segmenter.json",
            ],
        ),
    }
    for stage, (run, overrides) in stages.items():
        cfg = compose_conf([*TINY, "tracking.enabled=false", *overrides])
        with pytest.raises(SystemExit) as exited:
            hydra_entry(run, cfg)
        err = capsys.readouterr().err.strip()
        assert exited.value.code == 3, stage
        assert len(err.splitlines()) == 1 and "refused" in err and "evil" in err, (stage, err)
        assert not marker.exists(), f"{stage} ran the payload"
    # The mode-2 start reads the mode-1 checkpoint through the same reader.
    from dynocc.errors import CheckpointError

    module = PredictorModule("prednet", {"stack_sizes": [2, 4]}, mode=2)
    with pytest.raises(CheckpointError, match="refused"):
        module.load_model_weights(evil / "prednet/mode2.ckpt")
    assert not marker.exists()
    after = {p: p.stat().st_mtime_ns for p in (checkout / "models").rglob("*") if p.is_file()}
    assert after == before


def test_readme_headline_block_comes_from_the_headline_json_and_is_stable(tmp_path):
    import yaml

    from dynocc.report import README_BEGIN, README_END, headline_block, readme_with_headline
    from dynocc.report.readme import main

    headline = {
        "mse": {"dp_ego": 0.0141855, "last": 0.040587},
        "is": {"dp_ego": 5.5093711},
        "latency_ms": {"dp_ego": 312.0},
        "seg_iou_dyn": 0.67713,
    }
    rows = {"mse": {"dp_ego": "double_prong_predicted_ego", "last": "last_frame"}}
    block = headline_block(headline, rows)
    table = [line for line in block.splitlines() if line.startswith("| ")]
    assert table[0] == "| model | MSE ×1e-2 | IS (cells) |"  # no latency column
    assert table[1].startswith("| double prong + predicted masks")
    assert table[1].endswith("| 1.419 | 5.51 |")
    assert table[2] == "| last frame (no motion) | 4.059 |  |"
    assert "0.677" in block and "312" not in block and "reports/results.md" in block
    assert headline_block(headline, rows) == block  # the same metrics, the same text

    readme = f"# x\n\nintro\n\n## Results\n{README_BEGIN}\nold\n{README_END}\n\n## Next\n"
    out = readme_with_headline(readme, block)
    assert "old" not in out and block in out
    assert out.startswith("# x\n\nintro") and out.endswith(f"{README_END}\n\n## Next\n")
    assert readme_with_headline(out, block) == out  # idempotent
    with pytest.raises(ValueError, match="headline:begin"):
        readme_with_headline("# no block\n", block)

    # The CLI: a second run with unchanged metrics leaves the README byte-identical.
    (tmp_path / "headline.json").write_text(json.dumps(headline))
    (tmp_path / "params.yaml").write_text(yaml.safe_dump({"evaluate": {"headline": rows}}))
    (tmp_path / "README.md").write_text(readme)
    args = ["--readme", str(tmp_path / "README.md"), "--headline", str(tmp_path / "headline.json")]
    args += ["--params", str(tmp_path / "params.yaml")]
    assert main(args) == 0
    first = (tmp_path / "README.md").read_bytes()
    assert main(args) == 0 and (tmp_path / "README.md").read_bytes() == first
    assert "double prong + predicted masks" in first.decode()


# ----------------------------------------------------------------------------- pinned values
# The tiny run's results (seeded; CPU, 1 thread). A change here is a change of behaviour.
PINNED_SEGMENTER = {
    "iou_static": 0.94511,
    "iou_dynamic": 0.0,  # the one-epoch segmenter marks no cell dynamic
    "iou_mean": 0.47255,
    "precision_dynamic": 0.0,
    "recall_dynamic": 0.0,
}
PINNED_RGM_THRESHOLD = {
    "iou_static": 0.94072,
    "iou_dynamic": 0.04545,
    "iou_mean": 0.49309,
    "precision_dynamic": 0.28571,
    "recall_dynamic": 0.05128,
}
PINNED_SEGMENTER_PARAMETERS = 106786  # SalsaNext at width 0.125, 5 input channels
# The residual head (3 x 3 over 4 channels to 2: 74 weights) on every model of the tiny run.
PINNED_PREDICTOR_PARAMETERS = {"double_prong_predicted": 5686, "prednet": 2880, "prednet_ego": 2880}
PINNED_PREDICTOR_TEST_MSE = {
    # Implicit with the residual output: they start as the last frame (test MSE 0.0212522).
    "double_prong_predicted": {"mode1": 0.020586, "mode2": 0.020575},
    "prednet": {"mode1": 0.020404, "mode2": 0.020463},
    # Starts from the constant-velocity baseline with the border fill (test MSE 0.0091203)
    # and the vacated footprint's estimated masses (the vacated baseline, test MSE
    # 0.0090107); a few training steps take it below both.
    "prednet_ego": {"mode1": 0.008675, "mode2": 0.00867},
}
PINNED_EVAL_MSE = {
    "double_prong_predicted": 0.0205749,
    "prednet": 0.020463,
    "prednet_ego": 0.00867,
    "prednet_ego_planned": 0.0088246,
    "last_frame": 0.0212522,
    "constant_velocity_last_frame": 0.0101461,
    "ego_compensated_last_frame": 0.0103503,
    "constant_velocity_last_frame_border": 0.0091203,
    "ego_compensated_last_frame_border": 0.0092907,
    "constant_velocity_last_frame_border_vacated": 0.0090107,
    "ego_compensated_last_frame_border_vacated": 0.0091776,
}


def test_report_compares_each_row_with_the_baseline_of_the_same_information():
    from dynocc.report.results import comparison_lines, fair_baselines

    assert fair_baselines("prednet") == ("last_frame",)
    assert fair_baselines("prednet_ego") == (
        "constant_velocity_last_frame",
        "constant_velocity_last_frame_border",
        "constant_velocity_last_frame_border_vacated",
    )
    assert fair_baselines("mim_ego_planned") == (
        "ego_compensated_last_frame",
        "ego_compensated_last_frame_border",
        "ego_compensated_last_frame_border_vacated",
    )

    def row(mse, image_similarity):
        return {"mse": mse, "mse_se": 0.001, "image_similarity": image_similarity}

    results = {
        "double_prong_gt_ego": row(0.020, 5.0),
        "double_prong_predicted_ego": row(0.021, 7.0),
        "double_prong_none_ego": row(0.022, 6.0),
        "last_frame": row(0.04, 9.0),
        "constant_velocity_last_frame": row(0.0205, 6.5),
        "constant_velocity_last_frame_border": row(0.0195, 4.0),
        "ego_compensated_last_frame": row(0.02, 5.0),
    }
    text = "\n".join(comparison_lines(results))
    # double_prong_gt_ego is below constant_velocity_last_frame in both metrics but not
    # below its border fill: no row is below every baseline of its pose information.
    assert (
        "Of the 3 learned rows, none has a lower MSE than every baseline with the same pose "
        "information and none has also a lower Image Similarity"
    ) in text
    assert "| model | baseline |" not in text
    assert (
        "best first): double_prong_gt_ego 2.0000 ± 0.1000, double_prong_predicted_ego 2.1000"
        in text
    )
