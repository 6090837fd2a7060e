"""How a stage's MLflow run survives faults: signals (SIGINT, SIGTERM) raised as exceptions and
remembered, held off while a run ends; a locked SQL store's connections dropped between
retries; an ``http(s)://`` tracking server probed before a stage starts. Used by
:mod:`dynocc.mlflow_runs`."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import threading
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlparse

from dynocc.errors import TrackingError


class StageTerminated(SystemExit):
    """SIGTERM reached a stage: it stops at once (exit status 143) and its MLflow run is
    marked KILLED; a training stage resumes from its last whole epoch."""


# The signals (SIGINT, SIGTERM) that reached this process while a stage run was open.
SIGNALS_SEEN: list[int] = []


def _terminate(signum: int, _frame: Any) -> None:
    SIGNALS_SEEN.append(signum)
    raise StageTerminated(128 + signum)


def _interrupt(signum: int, _frame: Any) -> None:
    SIGNALS_SEEN.append(signum)
    raise KeyboardInterrupt


def watch_signals() -> dict[int, Any] | None:
    """SIGTERM raises :class:`StageTerminated`, SIGINT :class:`KeyboardInterrupt`, each
    remembered in ``SIGNALS_SEEN`` (emptied first; main thread only); the previous handlers."""
    if threading.current_thread() is not threading.main_thread():
        return None
    SIGNALS_SEEN.clear()
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGINT, _interrupt)
    return previous


def current_handlers() -> dict[int, Any] | None:
    """The SIGINT and SIGTERM handlers now (None off the main thread), for :func:`signals_held`."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}


@contextlib.contextmanager
def signals_held(
    previous: dict[int, Any] | None, deferred: list[int] | None = None
) -> Iterator[None]:
    """Hold off SIGINT and SIGTERM around store writes that must not be cut short (creating
    the store and the run, ending a run), then put back the ``previous`` handlers. A first
    signal is appended to ``deferred`` (for the caller to raise again) and otherwise ignored; a
    second one is raised at once (a way out of a wait on another process's store lock)."""
    if previous is None:
        yield
        return
    seen = [] if deferred is None else deferred

    def hold(signum: int, frame: Any) -> None:
        seen.append(signum)
        if len(seen) > 1 and signum == signal.SIGINT:
            _interrupt(signum, frame)
        elif len(seen) > 1:
            _terminate(signum, frame)

    for sig in previous:
        signal.signal(sig, hold)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def drop_pooled_connections(client: Any) -> None:
    """Close the SQL store's pooled connections (no-op for other stores)."""
    store = getattr(getattr(client, "_tracking_client", None), "store", None)
    engine = getattr(store, "engine", None)
    if engine is not None:
        with contextlib.suppress(Exception):
            engine.dispose()


# How long the reachability probe of a tracking server waits, in seconds.
PROBE_TIMEOUT_S = 3.0
# MLflow's HTTP retry defaults (7 retries, backoff factor 2) take about 4 minutes to give up on
# a server that went away; a stage uses these unless the environment sets them (about 10 s).
HTTP_DEFAULTS = {
    "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "3",
    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
    "MLFLOW_HTTP_REQUEST_TIMEOUT": "30",
}


def check_reachable(uri: str, timeout_s: float = PROBE_TIMEOUT_S) -> None:
    """Raise :class:`TrackingError` (one line naming ``uri``) when an ``http(s)://`` tracking
    server does not accept a TCP connection within ``timeout_s`` seconds; set MLflow's HTTP
    retry limits (:data:`HTTP_DEFAULTS`) unless the environment has them. Other stores (SQLite,
    files) are not probed."""
    parsed = urlparse(uri)
    if parsed.scheme not in ("http", "https"):
        return
    for name, value in HTTP_DEFAULTS.items():
        os.environ.setdefault(name, value)
    try:
        port = parsed.port or (443 if parsed.scheme == "https" else 80)
        with socket.create_connection((parsed.hostname or "", port), timeout=timeout_s):
            pass
    except (OSError, ValueError) as error:
        reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
        raise TrackingError(
            f"the MLflow tracking server {uri} cannot be reached ({reason or 'timed out'}); "
            "start it, or set tracking.uri to another store, or tracking.enabled=false"
        ) from error
