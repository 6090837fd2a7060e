"""MLflow runs under faults: every stage kind interrupted by SIGINT or SIGTERM ends its run and
its parent KILLED with exit status 130 / 143 (also an interrupt that lands inside a store write,
and a store still locked when the run ends); an unreachable tracking server fails at once with
one line; a stage that fails before its run opens still gets a FAILED run; one parent per DVC
experiment; a parent's summary names, per metric, the child that has it."""

from __future__ import annotations

import math
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import threading
import time

import pytest
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from dynocc import mlflow_faults, mlflow_runs
from dynocc.errors import ConfigError, TrackingError
from dynocc.stages import hydra_entry, tracked_run

EXP = {"DVC_EXP_NAME": "bushy-lamb", "DVC_EXP_BASELINE_REV": "0123456789abcdef"}


def stage_cfg(uri: str | None = None):
    return OmegaConf.create(
        {
            "paths": {"output_root": "."},
            "tracking": {"enabled": True, "uri": uri, "experiment": "dynocc"},
        }
    )


def runs_of(workdir) -> dict[str, object]:
    """Every run of the store, by run name."""
    client = MlflowClient(mlflow_runs.tracking_uri(workdir))
    experiment = client.get_experiment_by_name("dynocc").experiment_id
    return {run.info.run_name: run for run in client.search_runs([experiment])}


@pytest.fixture(scope="module")
def empty_store(tmp_path_factory):
    """An MLflow store with its tables made, once: creating them takes seconds."""
    path = tmp_path_factory.mktemp("store") / "mlflow.db"
    MlflowClient(f"sqlite:///{path}").search_experiments()
    return path


@pytest.fixture(autouse=True)
def interactive_sigint():
    """Every test starts with Python's own Ctrl-C handler, as an interactive shell gives it.
    A process started in the background of a non-interactive shell inherits SIGINT ignored,
    and Python then keeps it ignored; the stages restore whatever handler they found."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.fixture(autouse=True)
def store_in_workdir(request, empty_store):
    """Each test that has a scratch checkout starts with a copy of the empty store."""
    if "workdir" in request.fixturenames:
        import shutil

        shutil.copyfile(empty_store, request.getfixturevalue("workdir") / "mlflow.db")


@pytest.fixture
def in_experiment(monkeypatch):
    for key, value in EXP.items():
        monkeypatch.setenv(key, value)


# --------------------------------------------------------------------------- interrupts

DATA_STAGE = textwrap.dedent(
    """
    import time
    from omegaconf import OmegaConf
    from dynocc.stages import hydra_entry, tracked_run

    def run(cfg, sweep=None, output_dir=None):
        with tracked_run(cfg, "simulate", params={}):
            print("ready", flush=True)
            time.sleep(60)

    cfg = OmegaConf.create(
        {"paths": {"output_root": "."},
         "tracking": {"enabled": True, "uri": None, "experiment": "dynocc"}}
    )
    hydra_entry(run, cfg)
    """
)


@pytest.mark.parametrize(
    ("signal_number", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["int", "term"]
)
def test_an_interrupted_data_stage_exits_128_plus_signal_with_its_run_and_parent_killed(
    workdir, in_experiment, signal_number, status
):
    script = workdir / "stage.py"
    script.write_text(DATA_STAGE)
    process = subprocess.Popen(
        [sys.executable, str(script)],
        cwd=workdir,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert process.stdout.readline().strip() == "ready"
    process.send_signal(signal_number)
    assert process.wait(timeout=30) == status
    stderr = process.stderr.read()
    assert "Traceback" not in stderr, stderr
    runs = runs_of(workdir)
    assert runs["simulate"].info.status == "KILLED"
    assert runs["dvc-exp:bushy-lamb@0123456"].info.status == "KILLED"


def _fit_until(signal_number: int, logger) -> None:
    """A tiny Lightning fit that receives ``signal_number`` in its second batch."""
    import lightning as L
    import torch

    class Tiny(L.LightningModule):
        def __init__(self):
            super().__init__()
            self.layer = torch.nn.Linear(2, 1)

        def training_step(self, batch, batch_idx):
            if batch_idx == 1:
                signal.raise_signal(signal_number)
            return self.layer(batch[0]).pow(2).mean()

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    data = torch.utils.data.TensorDataset(torch.randn(16, 2))
    trainer = L.Trainer(
        max_epochs=1,
        logger=logger,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
    )
    trainer.fit(Tiny(), torch.utils.data.DataLoader(data, batch_size=4))


@pytest.mark.parametrize(
    ("signal_number", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["int", "term"]
)
def test_an_interrupted_lightning_fit_exits_128_plus_signal_with_runs_killed(
    workdir, signal_number, status
):
    """Lightning turns Ctrl-C into ``sys.exit(1)`` and finalises its logger as failed; the
    stage's run and its ``predictors`` parent are KILLED all the same."""
    from dynocc.stages import mlflow_logger

    predictors = mlflow_runs.SweepContext(
        marker=workdir / ".dvc" / "tmp" / "parent", name="predictors", tags={}
    )
    cfg = stage_cfg()

    def run(cfg, sweep=None, output_dir=None):
        with tracked_run(cfg, "train_predictor[prednet]", sweep=predictors, params={}) as tracker:
            _fit_until(signal_number, mlflow_logger(tracker, cfg, prefix="mode1"))

    with pytest.raises(SystemExit) as exited:
        hydra_entry(run, cfg)
    assert exited.value.code == status
    runs = runs_of(workdir)
    assert runs["train_predictor[prednet]"].info.status == "KILLED"
    assert runs["predictors"].info.status == "KILLED"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


class Locked:
    """Stands in for the store's writes: the first ``fails`` calls raise ``database is
    locked`` (what a write cut short by Ctrl-C left behind), then the real write runs."""

    def __init__(self, write, fails: int):
        self.write, self.fails, self.calls = write, fails, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.calls <= self.fails:
            raise MlflowException("(sqlite3.OperationalError) database is locked")
        return self.write(*args, **kwargs)


def test_an_interrupt_inside_a_store_write_ends_the_run_killed_despite_a_locked_store(
    workdir, in_experiment, monkeypatch, capsys
):
    """The evaluate case: Ctrl-C lands inside a metric write, and the store is still locked
    when the run ends; ending retries and the run and its parent end KILLED."""

    def run(cfg, sweep=None, output_dir=None):
        with tracked_run(cfg, "evaluate", params={}) as tracker:
            write = tracker.client.log_metric

            def interrupted_write(*args, **kwargs):  # Ctrl-C in the first write only
                monkeypatch.setattr(tracker.client, "log_metric", write)
                raise KeyboardInterrupt

            monkeypatch.setattr(tracker.client, "log_metric", interrupted_write)
            locked = Locked(tracker.client.set_terminated, fails=3)
            monkeypatch.setattr(tracker.client, "set_terminated", locked)
            tracker.log_metrics({"test/iou_dynamic": 0.5})

    with pytest.raises(SystemExit) as exited:
        hydra_entry(run, stage_cfg())
    assert exited.value.code == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err and "locked" not in err, err
    assert err.strip().splitlines()[-1] == (
        "dynocc: interrupted (SIGINT); the MLflow run is marked KILLED"
    )
    monkeypatch.undo()
    runs = runs_of(workdir)
    assert runs["evaluate"].info.status == "KILLED"
    assert runs["dvc-exp:bushy-lamb@0123456"].info.status == "KILLED"


def test_ctrl_c_while_the_store_and_run_are_created_is_held_then_kills_the_run(
    workdir, monkeypatch
):
    """A Ctrl-C during the first contact (table creation: cut short, it breaks the store)
    waits until the run exists, then ends it KILLED."""
    ensure = mlflow_runs.ensure_experiment

    def interrupted_ensure(*args, **kwargs):
        signal.raise_signal(signal.SIGINT)
        return ensure(*args, **kwargs)

    monkeypatch.setattr(mlflow_runs, "ensure_experiment", interrupted_ensure)
    with pytest.raises(KeyboardInterrupt):
        with mlflow_runs.stage_run("simulate", {}):
            pytest.fail("the stage body ran after Ctrl-C")
    assert runs_of(workdir)["simulate"].info.status == "KILLED"


def test_a_second_ctrl_c_while_the_store_is_opened_stops_at_once(workdir, monkeypatch):
    def stuck_ensure(*_args, **_kwargs):  # waiting, as on another process's store lock
        signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGINT)
        pytest.fail("the second Ctrl-C was held too")

    monkeypatch.setattr(mlflow_runs, "ensure_experiment", stuck_ensure)
    with pytest.raises(KeyboardInterrupt):
        with mlflow_runs.stage_run("simulate", {}):
            pytest.fail("the stage body ran after Ctrl-C")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_store_locked_by_another_connection_is_waited_for(workdir):
    with mlflow_runs.stage_run("evaluate", {}) as run:
        holder = sqlite3.connect(workdir / "mlflow.db", check_same_thread=False)
        holder.execute("BEGIN EXCLUSIVE")
        threading.Timer(1.0, holder.rollback).start()
    assert runs_of(workdir)["evaluate"].info.status == "FINISHED"
    assert run.run_id
    holder.close()


def test_a_store_that_stays_locked_gives_one_line_and_the_stage_error(workdir, monkeypatch, capsys):
    monkeypatch.setattr(mlflow_runs, "END_RETRY_S", 0.3)
    with pytest.raises(KeyboardInterrupt):
        with mlflow_runs.stage_run("evaluate", {}) as run:
            monkeypatch.setattr(run.client, "set_terminated", Locked(None, fails=10**6))
            raise KeyboardInterrupt
    (line,) = [x for x in capsys.readouterr().err.splitlines() if x.startswith("dynocc:")]
    assert f"could not mark MLflow run {run.run_id} KILLED" in line and "locked" in line


# --------------------------------------------------------------------------- tracking server


def test_an_unreachable_tracking_server_fails_at_once_with_one_line(workdir, capsys, monkeypatch):
    for name in mlflow_faults.HTTP_DEFAULTS:  # absent again after the test
        monkeypatch.setenv(name, "0")
        monkeypatch.delenv(name)
    uri = "http://127.0.0.1:9"
    started = time.monotonic()
    with pytest.raises(TrackingError, match="127.0.0.1:9"):
        with mlflow_runs.stage_run("simulate", {}, uri=uri):
            pytest.fail("the stage ran without its tracking server")

    def run(cfg, sweep=None, output_dir=None):
        with tracked_run(cfg, "simulate", params={}):
            pytest.fail("the stage ran without its tracking server")

    with pytest.raises(SystemExit) as exited:
        hydra_entry(run, stage_cfg(uri))
    assert time.monotonic() - started < 10
    assert exited.value.code == 6
    (line,) = [x for x in capsys.readouterr().err.splitlines() if x.startswith("dynocc:")]
    assert line.startswith("dynocc: tracking error:") and uri in line
    # A server that goes away later is given up on within seconds, not minutes.
    assert {name: os.environ[name] for name in mlflow_faults.HTTP_DEFAULTS} == (
        mlflow_faults.HTTP_DEFAULTS
    )


# --------------------------------------------------------------------------- failed stages


def test_a_stage_that_fails_before_its_run_opens_gets_a_failed_run(workdir, in_experiment):
    def run(cfg, sweep=None, output_dir=None):
        raise ConfigError("simulate.frames must be >= 1 (got 0)")

    run.__module__ = "dynocc.stages.simulate"
    with pytest.raises(SystemExit) as exited:
        hydra_entry(run, stage_cfg())
    assert exited.value.code == 2
    runs = runs_of(workdir)
    failed = runs["simulate"]
    assert failed.info.status == "FAILED"
    assert failed.data.tags["dynocc.error"].startswith("ConfigError: simulate.frames")
    assert failed.data.tags["dvc.exp_name"] == "bushy-lamb"
    assert runs["dvc-exp:bushy-lamb@0123456"].info.status == "FAILED"


def test_a_stage_that_fails_in_its_run_gets_no_second_run(workdir):
    def run(cfg, sweep=None, output_dir=None):
        with tracked_run(cfg, "preprocess", params={}):
            raise ConfigError("bad")

    with pytest.raises(SystemExit):
        hydra_entry(run, stage_cfg())
    (only,) = runs_of(workdir).values()
    assert only.info.status == "FAILED"


# --------------------------------------------------------------------------- parents


def test_each_dvc_experiment_has_its_own_parent(workdir, monkeypatch):
    monkeypatch.setenv("DVC_EXP_BASELINE_REV", EXP["DVC_EXP_BASELINE_REV"])
    parents = {}
    for name in ("bushy-lamb", "tiny-tern"):
        monkeypatch.setenv("DVC_EXP_NAME", name)
        for stage in ("simulate", "preprocess"):
            with mlflow_runs.stage_run(stage, {}) as run:
                pass
            client = MlflowClient(mlflow_runs.tracking_uri(workdir))
            parents.setdefault(name, set()).add(
                client.get_run(run.run_id).data.tags[mlflow_runs.PARENT_TAG]
            )
    assert all(len(ids) == 1 for ids in parents.values())
    assert parents["bushy-lamb"] != parents["tiny-tern"]
    runs = runs_of(workdir)
    for name in parents:
        parent = runs[f"dvc-exp:{name}@0123456"]
        assert parent.data.metrics["summary.children"] == 2.0
        assert parent.data.tags["dvc.exp_name"] == name


def test_a_summary_names_for_each_metric_the_child_that_has_it(workdir):
    sweep = mlflow_runs.SweepContext(marker=workdir / "parent", name="mixed", tags={})
    children = {
        "predictor good": {"mode2.test_mse": 0.1},
        "predictor bad": {"mode2.test_mse": 0.3},
        "predictor diverged": {"mode2.test_mse": math.nan},
        "segmenter": {"test/iou_dynamic": 0.4},
        "simulate": {},
    }
    for name, metrics in children.items():
        with mlflow_runs.stage_run(name, {}, sweep=sweep) as run:
            run.log_metrics(metrics)
    parent = runs_of(workdir)["mixed"]
    tags, metrics = parent.data.tags, parent.data.metrics
    assert tags["summary.best_child"] == "predictor good"
    assert tags["summary.best_metric"] == "mode2.test_mse"
    assert metrics["summary.best.mode2.test_mse"] == pytest.approx(0.1)
    assert tags["summary.best_child.test/iou_dynamic"] == "segmenter"
    assert metrics["summary.best.test/iou_dynamic"] == pytest.approx(0.4)
    for metric, direction in mlflow_runs.HEADLINE_METRICS:
        best = runs_of(workdir)[tags[f"summary.best_child.{metric}"]]
        assert best.data.metrics[metric] == metrics[f"summary.best.{metric}"], direction
