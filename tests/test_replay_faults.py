"""The replay (``pipelines/stream.py``, :mod:`dynocc.runtime.replay`) when its outputs or
the viewer cannot work, and when it is interrupted; no trained model: a stand-in
forecaster and segment feed the real sinks (:class:`~dynocc.runtime.viewer.RerunViewer`,
:class:`~dynocc.viz.stream_gif.GifWriter`).

* every output path and the viewer are checked before the models load: one ConfigError
  line naming the key, the path and the cause;
* an interrupt (Ctrl-C, SIGTERM) or an error leaves no temp file and no half-written output;
  the summary survives a failure while the GIF is written;
* the live viewer listens on 127.0.0.1 unless ``stream.viewer_address`` says otherwise, and
  says where.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from warm_python import STAGE_MODULES, WarmPython

from dynocc.config import validate_config
from dynocc.config.compose import compose_conf
from dynocc.errors import ConfigError, OutputError
from dynocc.grids import Cell
from dynocc.mlflow_runs import StageTerminated
from dynocc.runtime import replay, viewer
from dynocc.runtime.records import STEPS, ForecastRecord

CELLS = 8  # the stand-in grid, cells a side
QUIET = ["tracking.enabled=false", "stream.summary_every=0", "stream.backend=torch"]


class StandInForecaster:
    """What :func:`replay.replay` needs of a forecaster: ``observed`` and ``update``; the
    ``interrupt`` exception is raised at sweep ``interrupt_at`` (counted from 0)."""

    backend = "torch"
    precision = "32"
    observed = 2

    def __init__(self, interrupt_at: int | None = None, interrupt=KeyboardInterrupt):
        self.sweeps = 0
        self.interrupt_at = interrupt_at
        self.interrupt = interrupt

    def update(self, points, pose, timestamp_us, sensor_origin=None) -> ForecastRecord:
        if self.sweeps == self.interrupt_at:
            raise self.interrupt()
        self.sweeps += 1
        sgm = np.full((CELLS, CELLS), int(Cell.FREE), np.uint8)
        eogm = np.stack([np.full((CELLS, CELLS), 0.3), np.full((CELLS, CELLS), 0.5)])
        forecasting = self.sweeps >= self.observed
        return ForecastRecord(
            timestamp_us=timestamp_us,
            pose=pose,
            sgm=sgm,
            eogm=eogm.astype(np.float32),
            dynamic_mask=np.zeros((CELLS, CELLS), bool),
            future=np.repeat(eogm[None], 2, axis=0).astype(np.float32) if forecasting else None,
            future_poses=np.repeat(pose[None], 2, axis=0) if forecasting else None,
            timings_ms={step: 1.0 for step in (*STEPS, "total")},
        )


def stand_in_sweeps(frames: int = 5) -> list[SimpleNamespace]:
    """``frames`` sweeps 0.1 s apart, one return each, the vehicle still."""
    return [
        SimpleNamespace(
            points=np.array([[1.0, 2.0, 0.5, 0.0]], np.float32),
            pose=np.eye(4),
            timestamp_us=100_000 * k,
            sensor_origin=None,
        )
        for k in range(frames)
    ]


class Segment(list):
    """A segment as :func:`replay.replay` reads it: a name, a length, its sweeps in order."""

    name = "stand-in"

    @property
    def num_frames(self) -> int:
        return len(self)


@pytest.fixture
def stand_in(monkeypatch):
    """Patch the replay's model loading and data source; returns a setter for the
    forecaster the next :func:`replay.run` gets (counts how often models were loaded)."""
    state = {"forecaster": StandInForecaster(), "loads": 0}

    def from_run(*args, **kwargs):
        state["loads"] += 1
        return state["forecaster"]

    frames = Segment(stand_in_sweeps())
    monkeypatch.setattr(replay.StreamingForecaster, "from_run", staticmethod(from_run))
    monkeypatch.setattr(replay, "open_segments", lambda data: [frames])
    return state


def leftovers(folder: Path) -> list[Path]:
    """The temp files under ``folder`` (every writer here names them ``.<name>...tmp...``)."""
    return [p for p in folder.rglob("*") if ".tmp" in p.name]


# ------------------------------------------------------------------------- output paths


def test_a_writable_path_passes_and_its_folder_is_made(tmp_path):
    path = tmp_path / "new" / "deeper" / "replay.gif"
    replay.check_output_path("gif", path)
    assert path.parent.is_dir() and not path.exists()
    assert not leftovers(tmp_path)  # the probe file is gone


def test_a_directory_is_refused(tmp_path):
    with pytest.raises(OutputError, match=r"stream.gif: cannot write .*: it is a folder"):
        replay.check_output_path("gif", tmp_path)


def test_a_path_through_a_file_is_refused(tmp_path):
    (tmp_path / "plain").write_text("a file")
    path = tmp_path / "plain" / "inner" / "replay.rrd"
    with pytest.raises(OutputError, match=r"stream.recording: cannot write .*plain is a file"):
        replay.check_output_path("recording", path)


def test_an_unwritable_folder_is_refused_with_its_cause(tmp_path, monkeypatch):
    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(replay.tempfile, "mkstemp", denied)
    with pytest.raises(OutputError) as refused:
        replay.check_output_path("summary_path", tmp_path / "latency.json")
    message = str(refused.value)
    assert "\n" not in message
    assert f"stream.summary_path: cannot write {tmp_path / 'latency.json'}" in message
    assert message.endswith("permission denied")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_a_read_only_folder_is_refused(tmp_path):
    folder = tmp_path / "locked"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(OutputError, match="permission denied"):
            replay.check_output_path("gif", folder / "replay.gif")
    finally:
        folder.chmod(0o755)


def test_two_outputs_on_one_file_are_refused(tmp_path):
    stream = compose_conf(["stream.gif=out/a", "stream.summary_path=out/a"]).stream
    with pytest.raises(ConfigError, match="stream.summary_path and stream.gif are the same"):
        replay.check_outputs(stream, tmp_path)


def test_a_bad_gif_path_stops_the_replay_before_the_models_load(tmp_path, stand_in):
    (tmp_path / "plain").write_text("a file")
    cfg = compose_conf([*QUIET, "stream.gif=plain/replay.gif", "stream.summary_path=s.json"])
    started = time.perf_counter()
    with pytest.raises(OutputError, match=r"stream.gif: cannot write .*plain is a file"):
        replay.run(cfg, output_dir=tmp_path)
    assert time.perf_counter() - started < 5
    assert stand_in["loads"] == 0 and stand_in["forecaster"].sweeps == 0
    assert not (tmp_path / "s.json").exists()


# ------------------------------------------------------------------------------- viewer


@pytest.mark.parametrize(
    "platform, environ, shown",
    [
        ("linux", {}, False),
        ("linux", {"DISPLAY": ""}, False),
        ("linux", {"DISPLAY": ":0"}, True),
        ("linux", {"WAYLAND_DISPLAY": "wayland-0"}, True),
        ("darwin", {}, True),
        ("win32", {}, True),
    ],
)
def test_a_display_is_found_where_there_is_one(platform, environ, shown):
    assert viewer.display_available(platform, environ) is shown


def test_a_headless_viewer_request_fails_fast_in_one_line(tmp_path, stand_in, monkeypatch):
    pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")
    monkeypatch.setattr(viewer, "display_available", lambda: False)
    spawned = []
    monkeypatch.setattr(viewer, "spawn_viewer", lambda *a, **k: spawned.append(a))
    started = time.perf_counter()
    with pytest.raises(ConfigError) as refused:
        replay.run(compose_conf([*QUIET, "stream.viewer=true"]), output_dir=tmp_path)
    assert time.perf_counter() - started < 5
    message = str(refused.value)
    assert "\n" not in message and "stream.viewer=true needs a display" in message
    assert "stream.recording=" in message  # what to do instead
    assert stand_in["loads"] == 0 and not spawned


def test_a_missing_rerun_is_named_before_the_models_load(tmp_path, stand_in, monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "rerun", None)  # import rerun fails
    with pytest.raises(ConfigError, match="needs rerun-sdk"):
        replay.run(compose_conf([*QUIET, "stream.recording=r.rrd"]), output_dir=tmp_path)
    assert stand_in["loads"] == 0


def test_the_viewer_address_defaults_to_this_machine_only():
    cfg = validate_config(compose_conf())
    assert cfg.stream.viewer_address == viewer.LOOPBACK == "127.0.0.1"
    with pytest.raises(ConfigError, match="stream.viewer_address"):
        validate_config(compose_conf(["stream.viewer_address=localhost"]))
    validate_config(compose_conf(["stream.viewer_address=::1"]))


def record_spawns(monkeypatch, spawn_module) -> list[dict]:
    """Replace rerun's viewer start (its signature kept) by a list of its calls."""
    calls: list[dict] = []

    def spawn(*, port: int = 9876, extra_args=(), **others) -> None:
        calls.append({"port": port, "extra_args": list(extra_args), **others})

    monkeypatch.setattr(spawn_module, "_spawn_viewer", spawn)
    return calls


class StandInStream:
    def __init__(self):
        self.urls: list[str] = []

    def connect_grpc(self, url):
        self.urls.append(url)


@pytest.mark.parametrize(
    "address, listens, connects",
    [
        ("127.0.0.1", "127.0.0.1:9876", "rerun+http://127.0.0.1:9876/proxy"),
        ("0.0.0.0", "0.0.0.0:9876", "rerun+http://127.0.0.1:9876/proxy"),
        ("::", "[::]:9876", "rerun+http://[::1]:9876/proxy"),
        ("10.1.2.3", "10.1.2.3:9876", "rerun+http://10.1.2.3:9876/proxy"),
    ],
)
def test_the_viewer_binds_to_the_address_asked_for(monkeypatch, address, listens, connects):
    spawn_module = pytest.importorskip("rerun._spawn")
    calls = record_spawns(monkeypatch, spawn_module)
    stream = StandInStream()
    assert viewer.spawn_viewer(stream, address) == listens
    assert calls == [{"port": 9876, "extra_args": ["--bind", address]}]
    assert stream.urls == [connects]


def test_a_rerun_that_cannot_bind_is_refused(monkeypatch):
    spawn_module = pytest.importorskip("rerun._spawn")
    calls = []
    monkeypatch.setattr(spawn_module, "_spawn_viewer", lambda port: calls.append(port))
    with pytest.raises(ConfigError, match="cannot bind its viewer"):
        viewer.spawn_viewer(StandInStream())
    assert not calls


def test_a_live_viewer_listens_on_127_0_0_1_by_default_and_says_so(monkeypatch, capsys):
    spawn_module = pytest.importorskip("rerun._spawn")
    calls = record_spawns(monkeypatch, spawn_module)
    import rerun

    monkeypatch.setattr(rerun.RecordingStream, "connect_grpc", lambda self, url: None)
    shown = viewer.RerunViewer(spawn=True)
    assert calls[0]["extra_args"] == ["--bind", "127.0.0.1"]
    lines = [line for line in capsys.readouterr().out.splitlines() if "listens" in line]
    assert lines == ["viewer: rerun listens on 127.0.0.1:9876 (stream.viewer_address)"]
    shown.abort()


def test_the_replay_passes_the_configured_address(tmp_path, stand_in, monkeypatch):
    pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")
    monkeypatch.setattr(viewer, "display_available", lambda: True)
    addresses = []
    monkeypatch.setattr(
        viewer, "spawn_viewer", lambda stream, address, port: addresses.append(address) or "x"
    )
    replay.run(compose_conf([*QUIET, "stream.viewer=true"]), output_dir=tmp_path)
    replay.run(
        compose_conf([*QUIET, "stream.viewer=true", "stream.viewer_address=0.0.0.0"]),
        output_dir=tmp_path,
    )
    assert addresses == ["127.0.0.1", "0.0.0.0"]


# ------------------------------------------------------------------------ the whole replay

OUTPUTS = ["stream.gif=out/replay.gif", "stream.summary_path=out/latency.json"]


def test_a_replay_writes_each_output_whole(tmp_path, stand_in):
    pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")
    cfg = compose_conf([*QUIET, *OUTPUTS, "stream.recording=out/replay.rrd"])
    summary = replay.run(cfg, output_dir=tmp_path)
    assert summary["sweeps"] == 5 and summary["timed_sweeps"] == 3
    assert json.loads((tmp_path / "out/latency.json").read_text()) == summary
    assert (tmp_path / "out/replay.gif").stat().st_size > 0
    assert (tmp_path / "out/replay.rrd").stat().st_size > 0
    assert not leftovers(tmp_path)


@pytest.mark.parametrize("interrupt", [KeyboardInterrupt, StageTerminated, RuntimeError])
def test_an_interrupted_replay_leaves_no_temp_file(tmp_path, stand_in, interrupt):
    pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")
    stand_in["forecaster"] = StandInForecaster(interrupt_at=3, interrupt=interrupt)
    cfg = compose_conf([*QUIET, *OUTPUTS, "stream.recording=out/replay.rrd"])
    with pytest.raises(interrupt):
        replay.run(cfg, output_dir=tmp_path)
    assert stand_in["forecaster"].sweeps == 3  # it was interrupted mid-replay
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["out"]  # no output, no temp file


def test_a_gif_that_fails_to_write_keeps_the_summary(tmp_path, stand_in, monkeypatch):
    pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")
    from PIL import Image

    def full_disk(image, target, *args, **kwargs):
        Path(target).write_bytes(b"GIF89a half")  # part of it is on disk when the disk fills
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Image.Image, "save", full_disk)
    cfg = compose_conf([*QUIET, "stream.recording=out/replay.rrd", *OUTPUTS])
    with pytest.raises(OutputError, match="replay.gif: no space left on device"):
        replay.run(cfg, output_dir=tmp_path)
    assert json.loads((tmp_path / "out/latency.json").read_text())["sweeps"] == 5
    assert (tmp_path / "out/replay.rrd").exists()  # closed before the GIF
    assert not (tmp_path / "out/replay.gif").exists() and not leftovers(tmp_path)


def test_a_replay_with_no_timed_sweep_says_so(tmp_path, stand_in, capsys):
    cfg = compose_conf([*QUIET, "stream.max_frames=2", "stream.summary_path=latency.json"])
    summary = replay.run(cfg, output_dir=tmp_path)
    final = capsys.readouterr().out.strip().splitlines()[-1]
    assert summary["timed_sweeps"] == 0 and "total_ms_p50" not in summary
    assert final.startswith("replayed sweep 2/2: no timed sweep (the first 2 warm up")
    assert "0.0 ms" not in final


# --------------------------------------------------------------------- the command line

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def python(tmp_path_factory):
    """``python`` with the replay's imports done once for the command-line tests (each
    command still a process of its own: its command line, environment, status and stderr)."""
    environ = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    environ["PYTHONPATH"] = str(REPO_ROOT / "src")
    modules = (*STAGE_MODULES, "dynocc.runtime.replay")
    with WarmPython(tmp_path_factory.mktemp("warm"), environ, modules) as warm:
        yield warm


@pytest.mark.parametrize(
    "override, status, line, cold",
    [
        (
            "stream.gif=plain/replay.gif",
            5,
            "dynocc: output error: stream.gif: cannot write ",
            False,
        ),
        ("stream.viewer=true", 2, "dynocc: configuration error: stream.viewer=true needs a", False),
        # a cold interpreter too: what it prints while importing reaches stderr as well
        ("stream.gif=plain/replay.gif", 5, "dynocc: output error: stream.gif: cannot write ", True),
    ],
)
def test_the_command_line_refuses_in_one_line_with_its_exit_status(
    python, tmp_path, override, status, line, cold
):
    """``python pipelines/stream.py`` on a headless machine (no DISPLAY) with a GIF path
    through a file, or a live viewer: the status and one line on stderr, before the models
    load (``stream.models_dir`` does not exist: loading them would fail otherwise)."""
    import subprocess
    import sys

    if override.startswith("stream.viewer"):
        pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")
    (tmp_path / "plain").write_text("a file")
    environ = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    environ["PYTHONPATH"] = str(REPO_ROOT / "src")
    command = [
        str(REPO_ROOT / "pipelines" / "stream.py"),
        "tracking.enabled=false",
        f"stream.models_dir={tmp_path / 'no-models'}",
        override,
    ]
    run = (lambda argv, **kw: subprocess.run([sys.executable, *argv], **kw)) if cold else python.run
    done = run(command, cwd=tmp_path, env=environ, capture_output=True, text=True, timeout=120)
    assert done.returncode == status, done.stderr
    assert done.stderr.strip().splitlines() == [done.stderr.strip()]  # one line
    assert done.stderr.startswith(line)
    assert not leftovers(tmp_path)
