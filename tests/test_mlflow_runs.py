"""MLflow tracking: one store per checkout, sweeps as one parent run with children."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from dynocc import mlflow_runs


def test_store_is_absolute_and_follows_dvc_root(workdir, monkeypatch):
    assert mlflow_runs.tracking_uri() == f"sqlite:///{workdir / 'mlflow.db'}"
    nested = workdir / "a" / "b"
    nested.mkdir(parents=True)
    monkeypatch.chdir(nested)
    assert mlflow_runs.repo_root() == workdir
    monkeypatch.setenv("DVC_ROOT", "/somewhere/else")
    assert mlflow_runs.tracking_uri() == "sqlite:////somewhere/else/mlflow.db"
    assert mlflow_runs.artifact_location().startswith("file:///somewhere/else/mlartifacts")


def test_stage_run_logs_params_metrics_and_tags(workdir, monkeypatch):
    monkeypatch.setenv("DVC_EXP_NAME", "bushy-lamb")
    monkeypatch.setenv("DVC_EXP_BASELINE_REV", "0123456789abcdef")
    with mlflow_runs.stage_run("simulate", {"grid": {"size_cells": 128}, "offsets": [1, 5]}) as run:
        run.log_metrics({"frames": 12})
    client = MlflowClient(mlflow_runs.tracking_uri())
    logged = client.get_run(run.run_id)
    assert logged.data.params == {"grid.size_cells": "128", "offsets": "[1, 5]"}
    assert logged.data.metrics == {"frames": 12.0}
    assert logged.data.tags["dvc.exp_name"] == "bushy-lamb"
    assert logged.data.tags["dynocc.stage"] == "simulate"
    assert logged.info.status == "FINISHED"
    parent = client.get_run(logged.data.tags[mlflow_runs.PARENT_TAG])
    assert parent.info.run_name == "dvc-exp:bushy-lamb@0123456"


def test_variants_of_a_dvc_experiment_nest_under_its_parent(workdir, monkeypatch):
    """Inside ``dvc exp run`` the predictors and the ablation variants have no parent of
    their own: they nest under the experiment's, with every other stage."""
    from dynocc.config.compose import compose_conf
    from dynocc.stages.train_predictor import predictor_sweep
    from dynocc.stages.train_segmenter import ablation_sweep

    cfg = compose_conf(["segmenter.ablation_group=rgm_offsets"])
    assert predictor_sweep(cfg) is not None and ablation_sweep(cfg) is not None
    monkeypatch.setenv("DVC_EXP_NAME", "bushy-lamb")
    monkeypatch.setenv("DVC_EXP_BASELINE_REV", "0123456789abcdef")
    assert predictor_sweep(cfg) is None and ablation_sweep(cfg) is None
    with mlflow_runs.stage_run("train_predictor[prednet]", {}, sweep=predictor_sweep(cfg)) as run:
        pass
    client = MlflowClient(mlflow_runs.tracking_uri())
    parent = client.get_run(client.get_run(run.run_id).data.tags[mlflow_runs.PARENT_TAG])
    assert parent.info.run_name == "dvc-exp:bushy-lamb@0123456" and parent.info.status == "FINISHED"


def test_failed_stage_is_marked_failed(workdir):
    with pytest.raises(RuntimeError):
        with mlflow_runs.stage_run("simulate", {}) as run:
            raise RuntimeError("boom")
    assert MlflowClient(mlflow_runs.tracking_uri()).get_run(run.run_id).info.status == "FAILED"


def test_parallel_sweep_jobs_share_one_parent(workdir):
    sweep = mlflow_runs.SweepContext(
        marker=Path(workdir) / "sweep" / "parent", name="sweep:x", tags={}
    )
    run_ids: list[str] = []

    def job(i: int) -> None:
        with mlflow_runs.stage_run(f"job{i}", {"i": i}, sweep=sweep) as run:
            run_ids.append(run.run_id)

    threads = [threading.Thread(target=job, args=(i,)) for i in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    client = MlflowClient(mlflow_runs.tracking_uri())
    parents = {client.get_run(r).data.tags[mlflow_runs.PARENT_TAG] for r in run_ids}
    assert len(run_ids) == 4 and len(parents) == 1
    children = client.search_runs(
        [client.get_experiment_by_name("dynocc").experiment_id],
        filter_string=f"tags.`{mlflow_runs.PARENT_TAG}` = '{parents.pop()}'",
    )
    assert len(children) == 4


def test_disabled_tracking_writes_nothing(workdir):
    with mlflow_runs.stage_run("simulate", {"a": 1}, enabled=False) as run:
        run.log_metrics({"x": 1.0})
    assert not (workdir / "mlflow.db").exists()
