"""MLflow set-up shared by every stage: one tracking store per checkout, parent runs for sweeps.

Store
    ``sqlite:///<repo root>/mlflow.db`` with artifacts under ``<repo root>/mlartifacts``, both
    absolute. The repo root is ``$DVC_ROOT`` when DVC runs the stage (queued experiments run in
    a temp copy under ``.dvc/tmp/exps``, whose relative paths would be thrown away), otherwise
    the nearest folder above the working directory that holds ``dvc.yaml``.

Sweeps
    A Hydra multirun (any launcher: basic, joblib, submitit) or a batch of ``dvc exp run``
    experiments shows in MLflow as one parent run with a child run per job. Jobs of one sweep
    find their parent through a marker file (created with ``O_EXCL`` so that exactly one job
    creates the parent, even when jobs start in parallel on several hosts of a shared file
    system): ``<sweep dir>/mlflow_parent_run_id`` for Hydra, and
    ``<repo root>/.dvc/tmp/mlflow_parent_<baseline rev>_<experiment name>`` for DVC
    experiments, so every stage of one experiment shares a parent and two experiments never do.

Interrupts
    SIGINT and SIGTERM end a stage's run (and bring its parent up to date) as KILLED, also when
    a library turns the interrupt into another exit (Lightning's ``sys.exit(1)``). Ending a run
    retries a locked store for up to :data:`END_RETRY_S` seconds, with both signals held off.

Tracking servers
    An ``http(s)://`` tracking URI is probed before the stage starts: a server that cannot be
    reached fails the stage at once (:class:`~dynocc.errors.TrackingError`, exit status 6)
    rather than after MLflow's minutes of retries.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import signal
import socket
import subprocess
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dynocc.mlflow_faults import (
    SIGNALS_SEEN,
    StageTerminated,
    check_reachable,
    current_handlers,
    drop_pooled_connections,
    signals_held,
    watch_signals,
)

PARENT_TAG = "mlflow.parentRunId"
# Which process runs a stage's MLflow run: a later stage closes the runs of dead ones.
HOST_TAG = "dynocc.host"
PID_TAG = "dynocc.pid"


@dataclass
class SweepContext:
    """How the current process relates to a sweep, if it is part of one."""

    marker: Path  # file holding the parent run id
    name: str  # parent run name
    tags: dict[str, str]
    child_suffix: str = ""  # appended to the child's run name (a multirun job's overrides)


def repo_root(start: Path | None = None) -> Path:
    """The checkout this stage belongs to (``$DVC_ROOT`` wins), as an absolute path."""
    env_root = os.environ.get("DVC_ROOT")
    if env_root:
        return Path(env_root).resolve()
    here = (start or Path.cwd()).resolve()
    for candidate in (here, *here.parents):
        if (candidate / "dvc.yaml").exists():
            return candidate
    return here


def tracking_uri(root: Path | None = None) -> str:
    return f"sqlite:///{(root or repo_root()) / 'mlflow.db'}"


def artifact_location(root: Path | None = None) -> str:
    return ((root or repo_root()) / "mlartifacts").as_uri()


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Flatten nested mappings to dotted keys with string values (MLflow params)."""
    flat: dict[str, str] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, prefix=f"{name}."))
        else:
            flat[name] = json.dumps(value) if isinstance(value, list | tuple) else str(value)
    return flat


def git_commit(root: Path) -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def dvc_sweep_context(root: Path) -> SweepContext | None:
    """Parent-run context for ``dvc exp run`` (queued or not), keyed by the baseline commit
    and the experiment's name (``DVC_EXP_NAME``): one parent per experiment."""
    baseline = os.environ.get("DVC_EXP_BASELINE_REV")
    exp_name = os.environ.get("DVC_EXP_NAME")
    if not baseline or not exp_name:
        return None
    safe_name = re.sub(r"[^A-Za-z0-9._-]", "_", exp_name)
    return SweepContext(
        marker=root / ".dvc" / "tmp" / f"mlflow_parent_{baseline}_{safe_name}",
        name=f"dvc-exp:{exp_name}@{baseline[:7]}",
        tags={"dynocc.sweep": "dvc-exp", "dvc.baseline_rev": baseline, "dvc.exp_name": exp_name},
    )


def _resolve_parent(
    client: Any, experiment_id: str, sweep: SweepContext, timeout_s: float = 60.0
) -> str:
    """Return the sweep's parent run id, creating the parent if this job is the first.

    A marker left by an earlier store (``mlflow.db`` deleted since) is replaced.
    """
    sweep.marker.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(3):
        try:
            fd = os.open(sweep.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            run_id = _wait_for_marker(sweep.marker, timeout_s)
            if _run_exists(client, run_id):
                return run_id
            sweep.marker.unlink(missing_ok=True)
            continue
        parent = client.create_run(experiment_id, run_name=sweep.name, tags=sweep.tags)
        with os.fdopen(fd, "w") as marker:
            marker.write(parent.info.run_id)
        return parent.info.run_id
    raise RuntimeError(f"could not create or read the sweep parent marker {sweep.marker}")


def _wait_for_marker(marker: Path, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run_id = marker.read_text().strip() if marker.exists() else ""
        if run_id:
            return run_id
        time.sleep(0.2)
    return ""


def _run_exists(client: Any, run_id: str) -> bool:
    if not run_id:
        return False
    try:
        client.get_run(run_id)
    except Exception:
        return False
    return True


def ensure_experiment(client: Any, name: str, root: Path) -> str:
    experiment = client.get_experiment_by_name(name)
    if experiment is not None:
        return experiment.experiment_id
    try:
        return client.create_experiment(name, artifact_location=artifact_location(root))
    except Exception:  # another job created it meanwhile
        experiment = client.get_experiment_by_name(name)
        if experiment is None:
            raise
        return experiment.experiment_id


@contextlib.contextmanager
def stage_run(
    stage: str,
    params: Mapping[str, Any],
    experiment: str = "dynocc",
    uri: str | None = None,
    sweep: SweepContext | None = None,
    enabled: bool = True,
) -> Iterator[StageRun]:
    """Open an MLflow run for one stage execution; log params and standard tags.

    The run ends FINISHED, FAILED on an error, KILLED on SIGINT or SIGTERM (also when the
    interrupt reaches here as another exit, e.g. Lightning's ``sys.exit(1)`` after Ctrl-C, which
    is raised again as :class:`KeyboardInterrupt`).

    Args:
        stage: stage name (``simulate``, ``preprocess``, ...), used as run name and tag.
        params: the stage's resolved configuration (nested mapping), logged flattened.
        experiment: MLflow experiment name.
        uri: tracking URI; default the checkout's SQLite store.
        sweep: parent-run context when this job is part of a sweep; when None, a DVC
            experiment context is used if DVC set one.
        enabled: when False, yields a run object whose logging calls do nothing.

    Raises:
        TrackingError: an ``http(s)://`` tracking server cannot be reached.
    """
    if not enabled:
        yield StageRun(None, None, None)
        return
    import mlflow

    root = repo_root()
    uri = uri or tracking_uri(root)
    deferred: list[int] = []  # signals that arrived while the store and the run were created
    with signals_held(current_handlers(), deferred):
        client, experiment_id, tags = _open_store(stage, uri, experiment, root, sweep)
        sweep = sweep or dvc_sweep_context(root)
        run_name = f"{stage} {sweep.child_suffix}".strip() if sweep is not None else stage
        run = client.create_run(experiment_id, run_name=run_name, tags=tags)
        OPENED_RUNS.append(run.info.run_id)
    handle = StageRun(client, run.info.run_id, uri)
    status = "FAILED"
    previous = watch_signals()
    try:
        for signum in deferred[:1]:  # now the run exists to be marked KILLED
            signal.raise_signal(signum)
        if PARENT_TAG in tags:  # a parent finished by earlier children runs again
            client.update_run(tags[PARENT_TAG], status="RUNNING")
        handle.log_params(params)
        yield handle
        status = "FINISHED"
    except (StageTerminated, KeyboardInterrupt):
        status = "KILLED"
        raise
    except SystemExit as exit_:
        if SIGNALS_SEEN and SIGNALS_SEEN[-1] == signal.SIGINT:
            status = "KILLED"  # Ctrl-C that a library turned into an exit
            raise KeyboardInterrupt from exit_
        status = "FINISHED" if exit_.code in (None, 0) else "FAILED"
        raise
    finally:
        with signals_held(previous):
            end_run(client, experiment_id, run.info.run_id, status, tags.get(PARENT_TAG), uri)
        mlflow.set_tracking_uri(uri)


def _open_store(
    stage: str, uri: str, experiment: str, root: Path, sweep: SweepContext | None
) -> tuple[Any, str, dict[str, str]]:
    """The client, experiment id and the tags of a new stage run (parent included)."""
    from mlflow.tracking import MlflowClient

    check_reachable(uri)
    with _store_lock(uri):
        # The first client to touch a new SQLite store creates its tables; parallel sweep
        # jobs doing so at once collide, so the first contact is serialised.
        client = MlflowClient(tracking_uri=uri)
        experiment_id = ensure_experiment(client, experiment, root)
    sweep = sweep or dvc_sweep_context(root)
    tags = {"dynocc.stage": stage}
    if commit := git_commit(root):
        tags["git.commit"] = commit
    if exp_name := os.environ.get("DVC_EXP_NAME"):
        tags["dvc.exp_name"] = exp_name
    if sweep is not None:
        tags[PARENT_TAG] = _resolve_parent(client, experiment_id, sweep)
        tags.update(sweep.tags)
    close_dead_runs(client, experiment_id)
    tags.update({HOST_TAG: socket.gethostname(), PID_TAG: str(os.getpid())})
    return client, experiment_id, tags


# Run ids of the stage runs this process opened (to tell a stage that failed before its
# run opened: :func:`record_failed_stage`).
OPENED_RUNS: list[str] = []


def record_failed_stage(
    stage: str, error: BaseException, experiment: str = "dynocc", uri: str | None = None
) -> str | None:
    """Give a stage that failed before it opened its MLflow run a run of its own, FAILED
    (KILLED for an interrupt), tagged ``dynocc.error`` with the error's first line; it joins
    the DVC experiment's parent like any stage. Does nothing when this process opened a stage
    run already. Returns the new run's id, or None."""
    if OPENED_RUNS:
        return None
    root = repo_root()
    uri = uri or tracking_uri(root)
    with signals_held(current_handlers()):  # a Ctrl-C now would cut a store write short
        client, experiment_id, tags = _open_store(stage, uri, experiment, root, None)
        message = (str(error).strip().splitlines() or [type(error).__name__])[0]
        tags["dynocc.error"] = f"{type(error).__name__}: {message}"[:5000]
        run = client.create_run(experiment_id, run_name=stage, tags=tags)
        OPENED_RUNS.append(run.info.run_id)
        interrupted = isinstance(error, KeyboardInterrupt | StageTerminated)
        status = "KILLED" if interrupted else "FAILED"
        end_run(client, experiment_id, run.info.run_id, status, tags.get(PARENT_TAG), uri)
    return run.info.run_id


# How long ending a run retries a store that is locked or failing, in seconds.
END_RETRY_S = 5.0


def end_run(
    client: Any, experiment_id: str, run_id: str, status: str, parent_id: str | None, uri: str
) -> bool:
    """Mark ``run_id`` ended with ``status`` and bring its parent up to date, retrying for up to
    :data:`END_RETRY_S` seconds (a write that an interrupt cut short can leave a SQLite
    connection holding the lock: each retry drops the store's pooled connections). On giving
    up, one line on stderr (the next stage that starts marks a dead process's run KILLED).
    Returns whether the run was ended."""
    import sys

    deadline = time.monotonic() + END_RETRY_S
    quiet = logging.getLogger("mlflow.store.db.utils")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # a locked store logs a long traceback per attempt
    try:
        while True:
            try:
                client.set_terminated(run_id, status=status)
                if parent_id is not None:
                    with _store_lock(uri):
                        summarise_parent(client, experiment_id, parent_id)
                return True
            except Exception as error:
                if time.monotonic() >= deadline:
                    line = (str(error).strip().splitlines() or [type(error).__name__])[-1]
                    print(
                        f"dynocc: could not mark MLflow run {run_id} {status} in {uri}: "
                        f"{line[:200]}",
                        file=sys.stderr,
                    )
                    return False
                drop_pooled_connections(client)
                time.sleep(0.25)
    finally:
        quiet.setLevel(level)


# The headline metric of a child run, to name the best child in its parent's summary:
# (metric, "min" | "max"), the first a child has.
HEADLINE_METRICS = (("mode2.test_mse", "min"), ("test/iou_dynamic", "max"))


def summarise_parent(client: Any, experiment_id: str, parent_id: str) -> dict:
    """Bring a parent run up to date with its children: RUNNING while one is, then FINISHED
    (FAILED or KILLED if a child was), with ``summary.children`` (and per status) and, for
    each headline metric that a child has (a finite value), the best value
    (``summary.best.<metric>``) and the child that has it (tag ``summary.best_child.<metric>``);
    tags ``summary.best_child`` / ``summary.best_metric``: the first such metric's.
    Called whenever a child ends, so a parent never stays RUNNING after its last child."""
    children = client.search_runs(
        [experiment_id], filter_string=f"tags.`{PARENT_TAG}` = '{parent_id}'", max_results=5000
    )
    statuses = [child.info.status for child in children]
    summary: dict[str, float] = {"summary.children": float(len(children))}
    for status in set(statuses):
        summary[f"summary.children_{status.lower()}"] = float(statuses.count(status))
    named = False
    for metric, direction in HEADLINE_METRICS:
        scored = [c for c in children if math.isfinite(c.data.metrics.get(metric, math.nan))]
        if not scored:
            continue
        pick = min if direction == "min" else max
        best = pick(scored, key=lambda c: c.data.metrics[metric])
        summary[f"summary.best.{metric}"] = best.data.metrics[metric]
        client.set_tag(parent_id, f"summary.best_child.{metric}", best.info.run_name)
        if not named:  # the first headline metric that a child has names the best child
            client.set_tag(parent_id, "summary.best_child", best.info.run_name)
            client.set_tag(parent_id, "summary.best_metric", metric)
            named = True
    for key, value in summary.items():
        client.log_metric(parent_id, key, value)
    if "RUNNING" in statuses:
        client.update_run(parent_id, status="RUNNING")
    else:
        failed = next((s for s in ("FAILED", "KILLED") if s in statuses), None)
        client.set_terminated(parent_id, status=failed or "FINISHED")
    return summary


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        return True
    return True


def close_dead_runs(client: Any, experiment_id: str) -> list[str]:
    """Mark KILLED every RUNNING run of this host whose process is gone (a stage killed with
    ``kill -9``, or a machine that lost power), so that no run stays RUNNING forever. Runs of
    other hosts and of live processes (parallel sweep jobs) are left alone. Returns their ids."""
    host = socket.gethostname()
    closed = []
    running = client.search_runs(
        [experiment_id],
        filter_string=f"attributes.status = 'RUNNING' and tags.`{HOST_TAG}` = '{host}'",
        max_results=1000,
    )
    for run in running:
        pid = run.data.tags.get(PID_TAG, "")
        if pid.isdigit() and int(pid) != os.getpid() and not _process_alive(int(pid)):
            client.set_tag(
                run.info.run_id, "dynocc.closed_by", f"a later stage (pid {os.getpid()})"
            )
            client.set_terminated(run.info.run_id, status="KILLED")
            closed.append(run.info.run_id)
    return closed


@contextlib.contextmanager
def _store_lock(uri: str) -> Iterator[None]:
    """Exclusive lock beside a ``sqlite:///`` store (no-op for other stores)."""
    if not uri.startswith("sqlite:///"):
        yield
        return
    import fcntl

    lock_path = Path(uri.removeprefix("sqlite:///") + ".lock")
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


class StageRun:
    """Thin wrapper over an MLflow run id; every method is a no-op when tracking is off."""

    def __init__(self, client: Any, run_id: str | None, uri: str | None):
        self.client = client
        self.run_id = run_id
        self.uri = uri

    def log_params(self, params: Mapping[str, Any]) -> None:
        if self.client is None:
            return
        from mlflow.entities import Param

        flat = [Param(k, v[:6000]) for k, v in flatten(params).items()]
        for start in range(0, len(flat), 100):
            self.client.log_batch(self.run_id, params=flat[start : start + 100])

    def log_metrics(self, metrics: Mapping[str, float | None], step: int | None = None) -> None:
        """Log each numeric value (a None, e.g. a timing of a fully resumed stage, is left out)."""
        if self.client is None:
            return
        for key, value in metrics.items():
            if value is None:
                continue
            self.client.log_metric(self.run_id, key, float(value), step=step or 0)

    def log_artifact(self, path: Path | str, artifact_path: str | None = None) -> None:
        if self.client is None:
            return
        self.client.log_artifact(self.run_id, str(path), artifact_path)

    def log_figure(self, figure: Any, name: str) -> None:
        if self.client is None:
            return
        self.client.log_figure(self.run_id, figure, name)

    def set_tag(self, key: str, value: str) -> None:
        if self.client is not None:
            self.client.set_tag(self.run_id, key, value)


def hydra_sweep_context() -> SweepContext | None:
    """Parent-run context when the current Hydra job is part of a multirun, else None."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode
    except ImportError:
        return None
    if not HydraConfig.initialized():
        return None
    hydra_cfg = HydraConfig.get()
    if hydra_cfg.mode != RunMode.MULTIRUN:
        return None
    sweep_dir = Path(hydra_cfg.sweep.dir).resolve()
    overrides = [o for o in hydra_cfg.overrides.task if not o.startswith("hydra")]
    return SweepContext(
        marker=sweep_dir / "mlflow_parent_run_id",
        name=f"sweep:{hydra_cfg.job.name}@{sweep_dir.name}",
        tags={"dynocc.sweep": "hydra-multirun", "hydra.sweep_dir": str(sweep_dir)},
        child_suffix=" ".join(overrides),
    )
