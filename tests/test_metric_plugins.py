"""Prediction metrics as plug-ins (:mod:`dynocc.metrics.prediction`): the registry finds
them, and the accumulator, the evaluation's logging, the ``evaluate`` stage's files, the
report's table and MLflow pick up a new one with no other edit. The manual's example metric
(``docs/extending.md``, "A metric") is the new one. The built-ins' numbers are pinned to the
expressions they replace, bit for bit (the validation MSE picks the checkpoints)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from manual_examples import code_block, scratch_plugin
from scratch import enter_scratch_checkout

from dynocc import registry
from dynocc.metrics import (
    OccupancyPredictionMetrics,
    occupancy_probability,
    prediction_metrics,
    sequence_metrics,
)

ROOT = Path(__file__).resolve().parents[1]
OCCUPANCY = ("mse", "dynamic_mse", "image_similarity")
MOTION = (
    "moving_soft_iou",
    "moving_soft_iou_1s",
    "moving_mse",
    "occupancy_auc",
    "occupancy_soft_iou",
    "flow_epe",
)
BUILT_IN = (*OCCUPANCY, *MOTION)
#: The metrics with a per-horizon curve (the 1.0 s value has none).
CURVES = tuple(m for m in BUILT_IN if m != "moving_soft_iou_1s")


def random_masses(rng, shape) -> np.ndarray:
    """Valid (m_O, m_F) masses ``(*shape[:-3], 2, H, W)``."""
    m_o = rng.uniform(0, 1, shape[:-3] + shape[-2:])
    m_f = rng.uniform(0, 1, m_o.shape) * (1 - m_o)
    return np.stack([m_o, m_f], axis=-3)


@pytest.fixture
def manual_metric(tmp_path, monkeypatch):
    """The manual's example metric, as ``src/dynocc/metrics/prediction/mae.py`` would be."""
    code = code_block("extending.md", "A metric")
    with scratch_plugin(tmp_path, monkeypatch, "metric", "mae", code, [("metric", "mae")]) as pkg:
        yield pkg


def batch(rng, size=2, steps=3, cells=12, dtype=torch.float32):
    """Predicted and true masses ``(B, S, 2, H, W)`` and a 0/1 dynamic mask ``(B, S, H, W)``."""
    pred = torch.from_numpy(random_masses(rng, (size, steps, 2, cells, cells))).to(dtype)
    true = torch.from_numpy(random_masses(rng, (size, steps, 2, cells, cells))).to(dtype)
    mask = torch.from_numpy(rng.uniform(size=(size, steps, cells, cells)) < 0.2).to(dtype)
    return pred, true, mask


# ----------------------------------------------------------------------------- built-ins


def test_the_built_ins_are_found_in_table_order_with_their_presentation():
    metrics = prediction_metrics()
    assert tuple(m.name for m in metrics) == BUILT_IN
    occupancy, motion = metrics[:3], metrics[3:]
    assert [m.table_label for m in occupancy] == [
        "MSE ×1e-2",
        "dynamic MSE ×1e-3",
        "IS (cells)",
    ]
    assert [(m.scale, m.digits) for m in occupancy] == [(1e2, 3), (1e3, 3), (1.0, 2)]
    assert [m.log_scale for m in occupancy] == [False, False, True]
    assert not any(m.higher_is_better or m.needs_context for m in occupancy)
    assert [m.short_name for m in metrics] == [
        "mse",
        "dyn_mse",
        "is",
        "msiou",
        "msiou_1s",
        "mmse",
        "occ_auc",
        "occ_siou",
        "epe",
    ]
    assert [m.logged_per_batch for m in metrics] == [True, True, False] + [False] * 6
    assert [m.group for m in metrics] == ["occupancy"] * 3 + ["motion"] * 6
    assert all(m.needs_context for m in motion)
    assert [m.higher_is_better for m in motion] == [True, True, False, True, True, False]
    assert tuple(m.name for m in metrics if m.per_horizon) == CURVES
    assert set(registry.available("metric")) == set(BUILT_IN)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.float64])
def test_batch_means_are_the_validation_expressions_bit_for_bit(dtype):
    """``val/mse`` and ``val/dynamic_mse`` (the first picks the checkpoints) are the same
    operations on the same tensors as the expressions the evaluation logged before the
    metrics were plug-ins: equal bits and dtype, also under bf16 autocast."""
    rng = np.random.default_rng(0)
    pred, true, mask = batch(rng, dtype=dtype)
    mse, dynamic = prediction_metrics()[:2]
    for autocast in (False, True):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            p, t = occupancy_probability(pred), occupancy_probability(true)
            expected_mse = (p - t).pow(2).mean()
            expected_dynamic = ((p - t) * mask).pow(2).mean()
            got_mse, got_dynamic = mse.batch_mean(p, t, mask), dynamic.batch_mean(p, t, mask)
        for got, expected in ((got_mse, expected_mse), (got_dynamic, expected_dynamic)):
            assert got.dtype == expected.dtype
            assert torch.equal(got, expected)


def test_the_evaluation_logs_the_batch_means_and_accumulates_float64():
    """``ForecastModule._forecast_metrics`` returns (and logs) the loss and each per-batch
    metric, the same tensors as the expressions above; on ``test`` it also feeds the
    accumulator, whose per-step values are the float64 expressions of the accumulator before
    the plug-ins (``p m - t m`` for the dynamic MSE: equal bits on a 0/1 mask)."""
    from dynocc.lit.evaluation import BaselineModule

    rng = np.random.default_rng(1)
    observed = 2
    masses, _, mask = batch(rng, size=2, steps=5)
    module = BaselineModule("last_frame", observed=observed)
    logged = {}
    module.log = lambda key, value, **_: logged.__setitem__(key, value)
    future = module.predict_future({"masses": masses})
    items = {"masses": masses, "true_mask": mask[:, :, None]}
    loss = torch.tensor(0.5)
    values = module._forecast_metrics(items, future, "val", extra={"loss": loss})
    p = occupancy_probability(future)
    t = occupancy_probability(masses[:, observed:])
    m = mask[:, observed:]
    assert list(values) == ["loss", "mse", "dynamic_mse"]
    assert list(logged) == ["val/loss", "val/mse", "val/dynamic_mse"]
    assert torch.equal(values["mse"], (p - t).pow(2).mean())
    assert torch.equal(values["dynamic_mse"], ((p - t) * m).pow(2).mean())
    module.test_metrics.reset()
    module._forecast_metrics(items, future, "test")
    per_sequence = module.test_metrics.per_sequence()
    p64 = occupancy_probability(future.double())
    t64 = occupancy_probability(masses[:, observed:].double())
    m64 = m.double()
    assert torch.equal(per_sequence["mse"], (p64 - t64).pow(2).mean(dim=(-2, -1)))
    assert torch.equal(
        per_sequence["dynamic_mse"], (p64 * m64 - t64 * m64).pow(2).mean(dim=(-2, -1))
    )


def test_options_reach_the_metric_and_bad_ones_are_named():
    (similarity,) = [
        m
        for m in prediction_metrics({"image_similarity": {"missing_rule": "once"}})
        if m.name == "image_similarity"
    ]
    assert similarity.missing_rule == "once"
    with pytest.raises(ValueError, match="nonesuch"):
        prediction_metrics({"nonesuch": {}})
    with pytest.raises(ValueError, match="image_similarity"):
        prediction_metrics({"image_similarity": {"rule": "once"}})
    # The rule changes the values: a class missing from both maps costs 2 (H + W) or 0.
    p = np.full((1, 1, 6, 6), 0.5)  # only unknown cells
    reference = sequence_metrics(np.stack([p, 1 - p], axis=-3), np.stack([p, 1 - p], axis=-3), p)
    once = sequence_metrics(
        np.stack([p, 1 - p], axis=-3),
        np.stack([p, 1 - p], axis=-3),
        p,
        {"image_similarity": {"missing_rule": "once"}},
    )
    assert reference["image_similarity"][0, 0] == 2 * 2 * 12 and once["image_similarity"][0, 0] == 0


# ----------------------------------------------------------------------------- a new metric


def test_the_manual_metric_is_accumulated_and_logged(manual_metric):
    """The manual's MAE, one new file: last among the registered metrics, accumulated per
    window and step (known answer), summarised, and logged per batch as ``val/mae``."""
    from dynocc.lit.evaluation import BaselineModule

    metrics = prediction_metrics()
    assert tuple(m.name for m in metrics) == (*BUILT_IN, "mae")
    assert metrics[-1].table_label == "MAE ×1e-2" and metrics[-1].logged_per_batch
    rng = np.random.default_rng(2)
    pred, true, mask = batch(rng, size=3, steps=4)
    accumulator = OccupancyPredictionMetrics()
    accumulator.update(pred, true, mask)
    result = accumulator.compute()
    expected = np.abs(
        occupancy_probability(pred.double().numpy()) - occupancy_probability(true.double().numpy())
    ).mean(axis=(-2, -1))
    np.testing.assert_array_equal(accumulator.per_sequence()["mae"].numpy(), expected)
    assert float(result["mae"]) == pytest.approx(expected.mean(), rel=1e-12)
    assert result["mae_per_step"].shape == (4,) and float(result["mae_se"]) > 0
    assert list(result)[-4:] == ["mae", "mae_se", "mae_per_step", "mae_se_per_step"]
    assert sequence_metrics(pred, true, mask)["mae"] == pytest.approx(expected, rel=1e-12)

    module = BaselineModule("last_frame", observed=2)
    logged = {}
    module.log = lambda key, value, **_: logged.__setitem__(key, value)
    module._forecast_metrics({"masses": pred, "true_mask": mask[:, :, None]}, pred[:, 2:], "val")
    assert list(logged) == ["val/mse", "val/dynamic_mse", "val/mae"]


def test_the_manual_metric_reaches_the_row_the_table_and_the_headline_names(manual_metric):
    from dynocc.config.sections_models import headline_metrics
    from dynocc.report.tables import prediction_table
    from dynocc.stages.evaluate import _summary_row

    class Tested:  # what evaluate reads of a tested module
        test_metrics = OccupancyPredictionMetrics()

    rng = np.random.default_rng(3)
    Tested.test_metrics.update(*batch(rng, size=2, steps=2))
    Tested.test_summary = {k: v.numpy() for k, v in Tested.test_metrics.compute().items()}
    row = _summary_row(Tested, 1234, 5.0)
    assert list(row) == [
        "params_m",
        *[f"{m}{suffix}" for m in (*BUILT_IN, "mae") for suffix in ("", "_se")],
        "latency_ms",
        "test_windows",
    ]
    occupancy = [m for m in prediction_metrics() if m.group == "occupancy"]  # the models' table
    table = prediction_table({"last_frame": row}, occupancy)
    assert table.splitlines()[0] == (
        "| model | params (M) | MSE ×1e-2 | dynamic MSE ×1e-3 | IS (cells) | MAE ×1e-2 "
        "| latency (ms) |"
    )
    assert f"**{100 * row['mae']:.3f} ± {100 * row['mae_se']:.3f}**" in table
    assert headline_metrics()["mae"] == "mae"


@pytest.fixture
def baselines_checkout(tmp_path_factory):
    """The tiny configuration's simulated and preprocessed store in a scratch checkout."""
    from dynocc.config.compose import compose_conf
    from dynocc.stages import preprocess, simulate

    with pytest.MonkeyPatch.context() as patch:
        root = enter_scratch_checkout(tmp_path_factory.mktemp("checkout"), patch)
        simulate.run(compose_conf(["experiment=tiny"]))
        preprocess.run(compose_conf(["experiment=tiny"]))
        yield root


def test_evaluate_writes_the_manual_metric_everywhere(manual_metric, baselines_checkout):
    """``evaluate`` on the tiny store (the baselines only; no trained model): the new metric
    is in ``metrics/eval.json`` after the built-ins, in the per-horizon rows and its own
    per-horizon file, in the report's table and in the MLflow run, with no other edit."""
    from mlflow.tracking import MlflowClient

    from dynocc.config.compose import compose_conf
    from dynocc.mlflow_runs import tracking_uri
    from dynocc.stages import evaluate

    root = baselines_checkout
    results = evaluate.run(
        compose_conf(["experiment=tiny", "evaluate.models=[]", "evaluate.baselines=[last_frame]"])
    )
    saved = json.loads((root / "metrics/eval.json").read_text())
    assert saved == results and list(saved) == ["last_frame"]
    assert list(saved["last_frame"])[1 : 3 + 2 * len(BUILT_IN)] == [
        f"{m}{suffix}" for m in (*BUILT_IN, "mae") for suffix in ("", "_se")
    ]
    assert 0 < saved["last_frame"]["mae"] < 1
    curves = json.loads((root / "plots/eval_by_horizon.json").read_text())
    assert all(set(r) == {"model", "step", "seconds", *CURVES, "mae"} for r in curves)
    wide = json.loads((root / "plots/eval_by_horizon/mae.json").read_text())
    assert [r["last_frame"] for r in wide] == [r["mae"] for r in curves]
    assert "MAE ×1e-2" in (root / "reports/results.md").read_text()
    client = MlflowClient(tracking_uri(root))
    experiment = client.get_experiment_by_name("dynocc").experiment_id
    (run,) = [r for r in client.search_runs([experiment]) if r.info.run_name.startswith("evaluate")]
    assert run.data.metrics["last_frame.mae"] == pytest.approx(saved["last_frame"]["mae"])


# ----------------------------------------------------------------------------- dvc plots


def test_dvc_yaml_declares_one_curve_per_registered_metric():
    """``dvc.yaml``'s top-level plots are the generated block (``make params``), one curve
    per metric, each reading its column of the per-horizon table."""
    import yaml

    from dynocc.metrics.dvc_plots import main, plots_block, with_plots_block

    text = (ROOT / "dvc.yaml").read_text()
    assert with_plots_block(text, plots_block()) == text, "run `make params`"
    assert main(["--check", "--dvc-yaml", str(ROOT / "dvc.yaml")]) == 0
    plots = [next(iter(p.items())) for p in yaml.safe_load(text)["plots"]]
    assert [(key, spec["y"]) for key, spec in plots] == [
        (f"eval_{m}_by_horizon", {"plots/eval_by_horizon.json": m}) for m in CURVES
    ]


def test_a_new_metric_gets_its_dvc_curve_from_the_generator(manual_metric, tmp_path):
    import yaml

    from dynocc.metrics.dvc_plots import main

    dvc_yaml = tmp_path / "dvc.yaml"
    dvc_yaml.write_text((ROOT / "dvc.yaml").read_text())
    assert main(["--check", "--dvc-yaml", str(dvc_yaml)]) == 1
    assert main(["--write", "--dvc-yaml", str(dvc_yaml)]) == 0
    assert main(["--check", "--dvc-yaml", str(dvc_yaml)]) == 0
    written = yaml.safe_load(dvc_yaml.read_text())
    assert written["stages"] == yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    (mae,) = [p["eval_mae_by_horizon"] for p in written["plots"] if "eval_mae_by_horizon" in p]
    assert mae["y"] == {"plots/eval_by_horizon.json": "mae"} and mae["y_label"] == "MAE"
