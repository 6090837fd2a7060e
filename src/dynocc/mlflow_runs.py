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
    ``<repo root>/.dvc/tmp/mlflow_parent_<baseline rev>`` for DVC experiments, so all
    experiments derived from one baseline commit share a parent.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
    """Parent-run context for ``dvc exp run`` (queued or not), keyed by the baseline commit."""
    baseline = os.environ.get("DVC_EXP_BASELINE_REV")
    if not baseline or not os.environ.get("DVC_EXP_NAME"):
        return None
    return SweepContext(
        marker=root / ".dvc" / "tmp" / f"mlflow_parent_{baseline}",
        name=f"dvc-exp@{baseline[:7]}",
        tags={"dynocc.sweep": "dvc-exp", "dvc.baseline_rev": baseline},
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

    Args:
        stage: stage name (``simulate``, ``preprocess``, ...), used as run name and tag.
        params: the stage's resolved configuration (nested mapping), logged flattened.
        experiment: MLflow experiment name.
        uri: tracking URI; default the checkout's SQLite store.
        sweep: parent-run context when this job is part of a sweep; when None, a DVC
            experiment context is used if DVC set one.
        enabled: when False, yields a run object whose logging calls do nothing.
    """
    if not enabled:
        yield StageRun(None, None, None)
        return
    import mlflow
    from mlflow.tracking import MlflowClient

    root = repo_root()
    uri = uri or tracking_uri(root)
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
    run_name = f"{stage} {sweep.child_suffix}".strip() if sweep is not None else stage
    run = client.create_run(experiment_id, run_name=run_name, tags=tags)
    run_id = run.info.run_id
    if PARENT_TAG in tags:  # a parent finished by earlier children runs again
        client.update_run(tags[PARENT_TAG], status="RUNNING")
    handle = StageRun(client, run_id, uri)
    status = "FAILED"
    previous = _raise_on_sigterm()
    try:
        handle.log_params(params)
        yield handle
        status = "FINISHED"
    except (StageTerminated, KeyboardInterrupt):
        status = "KILLED"
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        client.set_terminated(run_id, status=status)
        if PARENT_TAG in tags:
            with _store_lock(uri):
                summarise_parent(client, experiment_id, tags[PARENT_TAG])
        mlflow.set_tracking_uri(uri)


# The headline metric of a child run, to name the best child in its parent's summary:
# (metric, "min" | "max"), the first a child has.
HEADLINE_METRICS = (("mode2.test_mse", "min"), ("test/iou_dynamic", "max"))


def summarise_parent(client: Any, experiment_id: str, parent_id: str) -> dict:
    """Bring a parent run up to date with its children: RUNNING while one is, then FINISHED
    (FAILED or KILLED if a child was), with ``summary.children`` (and per status) and the
    best child's headline metric (``summary.best.<metric>``, tag ``summary.best_child``).
    Called whenever a child ends, so a parent never stays RUNNING after its last child."""
    children = client.search_runs(
        [experiment_id], filter_string=f"tags.`{PARENT_TAG}` = '{parent_id}'", max_results=5000
    )
    statuses = [child.info.status for child in children]
    summary: dict[str, float] = {"summary.children": float(len(children))}
    for status in set(statuses):
        summary[f"summary.children_{status.lower()}"] = float(statuses.count(status))
    for metric, direction in HEADLINE_METRICS:
        scored = [c for c in children if metric in c.data.metrics]
        if scored:
            pick = min if direction == "min" else max
            best = pick(scored, key=lambda c: c.data.metrics[metric])
            summary[f"summary.best.{metric}"] = best.data.metrics[metric]
            client.set_tag(parent_id, "summary.best_child", best.info.run_name)
            break
    for key, value in summary.items():
        client.log_metric(parent_id, key, value)
    if "RUNNING" in statuses:
        client.update_run(parent_id, status="RUNNING")
    else:
        failed = next((s for s in ("FAILED", "KILLED") if s in statuses), None)
        client.set_terminated(parent_id, status=failed or "FINISHED")
    return summary


class StageTerminated(SystemExit):
    """SIGTERM reached a stage: it stops at once (exit status 143) and its MLflow run is
    marked KILLED; a training stage resumes from its last whole epoch."""


def _terminate(signum: int, _frame: Any) -> None:
    raise StageTerminated(128 + signum)


def _raise_on_sigterm() -> Any:
    """Turn SIGTERM into :class:`StageTerminated` (main thread only); the previous handler."""
    if threading.current_thread() is not threading.main_thread():
        return None
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _terminate)
    return previous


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
