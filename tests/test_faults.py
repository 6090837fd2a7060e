"""What a demanding user breaks on purpose, on tiny configurations:

* crafted and corrupt checkpoints: refused with one line naming the file, no code runs
  (:mod:`dynocc.lit.checkpoints`; every stage that reads one: ``tests/test_stages.py``,
  which has the pipeline's checkpoints at hand);
* corrupt simulator archives and store files (bad deflate data, bad CRC): one line naming
  the file; ``preprocess`` skips and lists a bad archive and goes on;
* byte-identical reruns, mode 0644 outputs, no temp file left by a failed write;
* the process pool's workers die with a stage killed with ``kill -9`` and write nothing
  after it.
"""

from __future__ import annotations

import hashlib
import os
import signal
import socket
import stat
import subprocess
import sys
import textwrap
import time
import zipfile
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pytest
import torch

from dynocc import io
from dynocc.config.compose import compose_conf
from dynocc.data import archive
from dynocc.errors import INPUT_ERRORS, ArchiveError, CheckpointError, StoreError
from dynocc.lit.checkpoints import module_from_checkpoint, read_checkpoint
from dynocc.lit.segmenter import SegmenterModule
from dynocc.store import grids as store

REPO_ROOT = Path(__file__).resolve().parents[1]
TINY = ["experiment=tiny", "tracking.enabled=false"]


class Payload:
    """Unpickling this runs ``touch <marker>``: the attack a checkpoint can carry."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def save_segmenter(path: Path, width: float = 0.125) -> dict:
    """A real Lightning-layout checkpoint of a tiny segmenter."""
    torch.manual_seed(0)
    module = SegmenterModule(in_channels=2, width=width, log_figures=False)
    state = {
        "state_dict": module.state_dict(),
        "hyper_parameters": dict(module.hparams),
        "epoch": 3,
        "pytorch-lightning_version": "2.6.6",
    }
    torch.save(state, path)
    return state


def craft(path: Path, marker: Path, valid: dict | None = None) -> None:
    """A checkpoint whose unpickling runs the payload; ``valid``: a real checkpoint that also
    carries it (it would load and work under ``weights_only=False``)."""
    state = dict(valid) if valid is not None else {"state_dict": {}, "hyper_parameters": {}}
    state["hyper_parameters"] = {**state["hyper_parameters"], "note": Payload(marker)}
    torch.save(state, path)


def test_the_payload_is_real_under_an_unsafe_load(tmp_path):
    """Guard for the tests below: the crafted file does run code when unpickled unsafely."""
    marker = tmp_path / "ran"
    craft(tmp_path / "evil.ckpt", marker)
    torch.load(tmp_path / "evil.ckpt", weights_only=False)
    assert marker.exists()


@pytest.mark.parametrize("valid", [False, True], ids=["bare", "inside-a-valid-checkpoint"])
def test_a_crafted_checkpoint_is_refused_and_its_payload_never_runs(tmp_path, valid):
    marker = tmp_path / "ran"
    good = save_segmenter(tmp_path / "good.ckpt") if valid else None
    craft(tmp_path / "evil.ckpt", marker, good)
    with pytest.raises(CheckpointError, match=r"evil\.ckpt refused") as error:
        module_from_checkpoint(SegmenterModule, tmp_path / "evil.ckpt")
    assert "\n" not in str(error.value)
    assert not marker.exists(), "the payload ran"
    assert isinstance(error.value, INPUT_ERRORS), "a stage exits with status 3"


def test_a_real_checkpoint_round_trips_exactly(tmp_path):
    state = save_segmenter(tmp_path / "good.ckpt")
    module = module_from_checkpoint(SegmenterModule, tmp_path / "good.ckpt")
    assert not module.training
    for key, value in state["state_dict"].items():
        torch.testing.assert_close(module.state_dict()[key], value, rtol=0, atol=0)
    assert read_checkpoint(tmp_path / "good.ckpt")["epoch"] == 3
    overridden = module_from_checkpoint(
        SegmenterModule, tmp_path / "good.ckpt", decision_threshold=0.3
    )
    assert overridden.hparams.decision_threshold == 0.3


@pytest.mark.parametrize(
    "damage, message",
    [
        ("missing", "does not exist"),
        ("empty", "is empty"),
        ("truncated", "is not readable"),
        # seeds whose bytes fail torch's weights-only unpickler as UnpicklingError (0),
        # IndexError (17), UnicodeDecodeError (54) and KeyError (62)
        *((f"random{seed}", "is not readable|is corrupt") for seed in (0, 17, 54, 62)),
        ("not-lightning", "not a dynocc Lightning checkpoint"),
        ("wrong-width", "weights do not fit"),
        ("wrong-hparams", "does not describe a SegmenterModule"),
    ],
)
def test_a_broken_checkpoint_is_one_line_naming_the_file(tmp_path, damage, message):
    path = tmp_path / "model.ckpt"
    state = save_segmenter(tmp_path / "good.ckpt")
    data = (tmp_path / "good.ckpt").read_bytes()
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage.startswith("random"):  # seeded: random bytes fail in many ways
        seed = int(damage.removeprefix("random"))
        path.write_bytes(np.random.default_rng(seed).bytes(4096))
    elif damage == "not-lightning":
        torch.save({"weights": torch.zeros(3)}, path)
    elif damage == "wrong-width":
        wider = save_segmenter(tmp_path / "wide.ckpt", width=0.25)
        torch.save({**wider, "hyper_parameters": state["hyper_parameters"]}, path)
    elif damage == "wrong-hparams":
        torch.save({**state, "hyper_parameters": {"in_channels": 2, "depth": 7}}, path)
    with pytest.raises(CheckpointError, match=message) as error:
        module_from_checkpoint(SegmenterModule, path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)


# ----------------------------------------------------------------------------- data files


def damage_member(path: Path, member: str) -> None:
    """Overwrite the middle of ``member``'s compressed bytes inside the zip ``path`` (what a
    bad disk or a broken copy does): its deflate stream no longer decodes."""
    with zipfile.ZipFile(path) as archive_file:
        info = archive_file.getinfo(member)
    with open(path, "r+b") as handle:
        handle.seek(info.header_offset + 26)
        name_length, extra_length = np.frombuffer(handle.read(4), "<u2")
        start = info.header_offset + 30 + int(name_length) + int(extra_length)
        handle.seek(start + info.compress_size // 3)
        handle.write(bytes(range(256)) * max(1, info.compress_size // 3 // 256))


def largest_member(path: Path) -> str:
    with zipfile.ZipFile(path) as archive_file:
        return max(archive_file.infolist(), key=lambda i: i.compress_size).filename


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    """The tiny ``simulate`` and ``preprocess`` run twice with one seed, in two folders."""
    from dynocc.stages import preprocess, simulate

    roots = []
    for name in ("first", "second"):
        root = tmp_path_factory.mktemp(name)
        (root / "dvc.yaml").write_text("stages: {}\n")
        with pytest.MonkeyPatch.context() as patch:
            patch.chdir(root)
            simulate.run(compose_conf(TINY))
            preprocess.run(compose_conf(TINY))
        roots.append(root)
    return roots


def test_one_seed_gives_byte_identical_data_files_with_mode_0644(tiny_runs):
    first, second = tiny_runs
    files = sorted(p.relative_to(first) for p in (first / "data").rglob("*.npz"))
    assert len(files) == 6, "3 archives and 3 store files"
    for relative in files:
        assert sha256(first / relative) == sha256(second / relative), relative
        assert stat.S_IMODE((first / relative).stat().st_mode) == 0o644, relative
    for relative in ("data/sim/manifest.json", "data/grids/manifest.json"):
        assert (first / relative).read_bytes() == (second / relative).read_bytes()
    # Timings live in the metrics only.
    attrs = store.read_attrs(first / files[-1])
    assert "seconds" not in attrs["stats"] and "wall_seconds" not in attrs["stats"]
    assert "seconds" not in archive.read_attrs(first / files[0])["stats"]


def test_a_failed_write_leaves_no_temp_file_and_temp_names_are_ignored(tmp_path):
    target = tmp_path / "out" / "segment.npz"
    with pytest.raises(ValueError):
        io.save_npz(target, good=np.zeros(3), bad=np.array([object()], dtype=object))
    assert list((tmp_path / "out").iterdir()) == [], "no output and no temp file"
    with io.atomic_path(target, suffix=".npz") as tmp:
        temp_name = tmp.name
    for ignore_file in (".gitignore", ".dvcignore"):
        patterns = [
            line.strip().lstrip("/")
            for line in (REPO_ROOT / ignore_file).read_text().splitlines()
            if line.strip() and not line.startswith("#")
        ]
        assert any(fnmatch(temp_name, p) for p in patterns), (ignore_file, temp_name)


def test_a_corrupt_archive_names_itself_and_preprocess_skips_and_lists_it(
    tiny_runs, tmp_path, monkeypatch
):
    import shutil

    from dynocc.stages import preprocess

    root = tmp_path / "checkout"
    shutil.copytree(tiny_runs[0] / "data" / "sim", root / "data" / "sim")
    (root / "dvc.yaml").write_text("stages: {}\n")
    monkeypatch.chdir(root)
    bad = sorted((root / "data/sim/segments").glob("*.npz"))[1]
    damage_member(bad, largest_member(bad))
    with pytest.raises(ArchiveError, match=rf"archive .*{bad.name} is corrupt") as error:
        list(archive.read_segment(bad))
    assert "\n" not in str(error.value)
    assert not archive.is_complete(bad), "a simulate rerun redoes it"
    metrics = preprocess.run(compose_conf(TINY))
    assert metrics["segments"] == 2
    assert [s["name"] for s in metrics["skipped_segments"]] == [bad.stem]
    assert bad.name in metrics["skipped_segments"][0]["error"]
    # An archive whose zip directory is gone cannot even be opened: skipped the same way.
    bad.write_bytes(bad.read_bytes()[:100])
    shutil.rmtree(root / "data/grids")
    metrics = preprocess.run(compose_conf(TINY))
    assert [s["name"] for s in metrics["skipped_segments"]] == [bad.stem]


def test_a_corrupt_store_file_names_itself_and_is_not_complete(tiny_runs, tmp_path):
    import shutil

    source = sorted((tiny_runs[0] / "data/grids/segments").glob("*.npz"))[0]
    path = tmp_path / source.name
    shutil.copyfile(source, path)
    assert store.is_complete(path)
    damage_member(path, largest_member(path))
    assert not store.is_complete(path), "a bit-rotted file is redone, not trusted"
    with pytest.raises(StoreError, match=rf"store file .*{path.name} is corrupt"):
        store.read_segment_grids(path)
    with pytest.raises(StoreError, match="fails its CRC check|is corrupt"):
        store.verify(path)


# ----------------------------------------------------------------------------- process pool

POOL_SCRIPT = textwrap.dedent(
    """
    import os, sys, time
    from pathlib import Path
    from dynocc.stages.pool import run_segments

    out = Path(sys.argv[1])

    def slow_segment(index):
        (out / f"started-{os.getpid()}-{index}").touch()
        time.sleep(1.0)
        (out / f"done-{index}").touch()
        return {"index": index}

    if __name__ == "__main__":
        run_segments(slow_segment, [(i,) for i in range(12)], [1] * 12, 2, "test")
    """
)


@pytest.mark.parametrize("signal_number", [signal.SIGKILL, signal.SIGTERM], ids=["kill-9", "term"])
def test_pool_workers_die_with_their_parent_and_write_nothing_after(tmp_path, signal_number):
    script = tmp_path / "pool_job.py"
    script.write_text(POOL_SCRIPT)
    out = tmp_path / "out"
    out.mkdir()
    parent = subprocess.Popen(
        [sys.executable, str(script), str(out)], stderr=subprocess.DEVNULL, cwd=tmp_path
    )
    deadline = time.monotonic() + 60
    while len(list(out.glob("started-*"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = {int(p.name.split("-")[1]) for p in out.glob("started-*")}
    assert len(workers) == 2, "two workers started"
    parent.send_signal(signal_number)
    parent.wait(timeout=10)
    killed_at = time.time()
    time.sleep(5.0)
    alive = [pid for pid in workers if Path(f"/proc/{pid}").exists() and _not_zombie(pid)]
    assert alive == [], "workers outlived their parent"
    late = [p.name for p in out.iterdir() if p.stat().st_mtime > killed_at]
    assert late == [], f"written after the parent died: {late}"
    assert len(list(out.glob("done-*"))) < 12


def _not_zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


# ----------------------------------------------------------------------------- stale stores


class Interrupted(BaseException):
    """Stands for a kill in the middle of a stage (nothing catches it)."""


def test_a_store_never_mixes_two_configurations_and_readers_refuse_a_stale_one(
    tiny_runs, tmp_path, monkeypatch, capsys
):
    import shutil

    from dynocc.stages import hydra_entry, preprocess, train_segmenter
    from dynocc.stages.preprocess import checked_store

    root = tmp_path / "checkout"
    shutil.copytree(tiny_runs[0] / "data", root / "data")
    (root / "dvc.yaml").write_text("stages: {}\n")
    monkeypatch.chdir(root)
    manifest = root / "data/grids/manifest.json"
    assert checked_store(compose_conf(TINY), "data/grids")["made_with"]["params"]["alpha"] == 0.9

    # A re-run with another alpha, killed after its first segment: no manifest is left that
    # lists segments of both configurations.
    write = store.write_segment_grids
    calls = []

    def write_then_die(*args, **kwargs):
        if calls:
            raise Interrupted
        calls.append(args[0])
        write(*args, **kwargs)

    monkeypatch.setattr(store, "write_segment_grids", write_then_die)
    with pytest.raises(Interrupted):  # in this process, so that the patch applies
        preprocess.run(compose_conf([*TINY, "preprocess.alpha=0.5", "preprocess.num_workers=1"]))
    monkeypatch.setattr(store, "write_segment_grids", write)
    assert len(calls) == 1 and not manifest.exists()
    with pytest.raises(StoreError, match="manifest .* does not exist: run the preprocess"):
        checked_store(compose_conf(TINY), "data/grids")

    # Finished, the store is alpha 0.5 throughout; a reader configured with 0.9 refuses it,
    # one line and exit 3, before any training.
    preprocess.run(compose_conf([*TINY, "preprocess.alpha=0.5"]))
    capsys.readouterr()  # the progress bars so far
    assert checked_store(compose_conf([*TINY, "preprocess.alpha=0.5"]), "data/grids")
    cfg = compose_conf([*TINY, "segmenter.checkpoint_dir=models/stale"])
    with pytest.raises(SystemExit) as exited:
        hydra_entry(train_segmenter.run, cfg)
    err = capsys.readouterr().err.strip()
    assert exited.value.code == 3 and len(err.splitlines()) == 1
    assert "params.alpha=0.5" in err and "0.9" in err and "re-run preprocess" in err
    assert not (root / "models/stale").exists(), "nothing trained"

    # A bit-rotted store file is named before training starts.
    good = compose_conf([*TINY, "preprocess.alpha=0.5", "segmenter.checkpoint_dir=models/rot"])
    bad = sorted((root / "data/grids/segments").glob("*.npz"))[0]
    damage_member(bad, largest_member(bad))
    with pytest.raises(SystemExit) as exited:
        hydra_entry(train_segmenter.run, good)
    err = capsys.readouterr().err.strip()
    assert exited.value.code == 3 and bad.name in err and len(err.splitlines()) == 1
    assert not (root / "models/rot").exists()


def test_masks_of_another_store_are_refused(tmp_path):
    from dynocc.store.masks import check_masks

    (tmp_path / "manifest.json").write_text('{"store_fingerprint": "aaaa", "segments": []}')
    assert check_masks(tmp_path, {"fingerprint": "aaaa"})["store_fingerprint"] == "aaaa"
    with pytest.raises(StoreError, match="another grid store.*re-run generate_masks"):
        check_masks(tmp_path, {"fingerprint": "bbbb"})


# ----------------------------------------------------------------------------- exact resume


class KillAt:
    """A Lightning callback that stops training like a kill would, at the start of batch
    ``batch`` of epoch ``epoch`` (of predictor mode ``mode``, if given)."""

    def __new__(cls, epoch: int, batch: int, mode: int | None = None):
        from lightning.pytorch.callbacks import Callback

        class _KillAt(Callback):
            def on_train_batch_start(self, trainer, module, _batch, batch_idx):
                if mode is not None and module.hparams.get("mode") != mode:
                    return
                if trainer.current_epoch == epoch and batch_idx == batch:
                    raise Interrupted

        return _KillAt()


def _without_timings(value, prefix: str = "") -> dict:
    """A stage's result flattened to ``{"a.b": value}``, without its timings."""
    flat = {}
    for key, item in value.items():
        if "seconds" in key:
            continue
        if isinstance(item, dict):
            flat.update(_without_timings(item, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = item
    return flat


RESUME_CASES = {
    "segmenter": (
        "train_segmenter",
        [
            "segmenter.max_epochs=3",
            "segmenter.checkpoint_dir=models/seg",
            "segmenter.metrics_path=metrics/seg.json",
        ],
        "segmenter.resume=true",
        {"epoch": 1, "batch": 1},
    ),
    "predictor-mode1": (
        "train_predictor",
        [
            "predictor.family=prednet",
            "predictor.name=p",
            "predictor.mode1.max_epochs=3",
            "predictor.mode2.max_epochs=2",
        ],
        "predictor.resume=true",
        {"epoch": 1, "batch": 0, "mode": 1},
    ),
    "predictor-mode2": (
        "train_predictor",
        [
            "predictor.family=prednet",
            "predictor.name=p",
            "predictor.mode1.max_epochs=2",
            "predictor.mode2.max_epochs=3",
        ],
        "predictor.resume=true",
        {"epoch": 2, "batch": 0, "mode": 2},
    ),
}


@pytest.mark.parametrize("case", sorted(RESUME_CASES))
def test_a_killed_training_resumes_to_the_metrics_of_an_uninterrupted_one(
    tiny_runs, tmp_path, monkeypatch, case
):
    import importlib
    import shutil

    stage_name, overrides, resume, kill = RESUME_CASES[case]
    stage = importlib.import_module(f"dynocc.stages.{stage_name}")
    make_trainer = stage.make_trainer
    results, weights = {}, {}
    for run in ("uninterrupted", "killed"):
        root = tmp_path / run
        shutil.copytree(tiny_runs[0] / "data", root / "data")
        (root / "dvc.yaml").write_text("stages: {}\n")
        monkeypatch.chdir(root)
        cfg = [*TINY, *overrides, "predictor.mask_source=gt"]
        if run == "killed":

            def killing(cfg_, max_epochs, logger, callbacks, **kwargs):
                return make_trainer(
                    cfg_, max_epochs, logger, [*callbacks, KillAt(**kill)], **kwargs
                )

            monkeypatch.setattr(stage, "make_trainer", killing)
            with pytest.raises(Interrupted):
                stage.run(compose_conf(cfg))
            monkeypatch.setattr(stage, "make_trainer", make_trainer)
            cfg = [*cfg, resume]
        results[run] = _without_timings(stage.run(compose_conf(cfg)))
        weights[run] = {
            path.name: read_checkpoint(path)["state_dict"]
            for path in sorted((root / "models").rglob("*.ckpt"))
        }
    killed, uninterrupted = results["killed"], results["uninterrupted"]
    assert killed.keys() == uninterrupted.keys()
    for key, value in uninterrupted.items():
        if isinstance(value, float):
            assert killed[key] == pytest.approx(value, abs=1e-6, rel=0), key
        else:
            assert killed[key] == value, key
    # The weights of every checkpoint (best and last, each mode) are those of the
    # uninterrupted run.
    assert weights["killed"].keys() == weights["uninterrupted"].keys()
    for name, state in weights["uninterrupted"].items():
        for key, tensor in state.items():
            torch.testing.assert_close(weights["killed"][name][key], tensor, rtol=0, atol=1e-6)


def test_a_resumable_checkpoint_of_another_configuration_is_refused(
    tiny_runs, tmp_path, monkeypatch, capsys
):
    import shutil

    from dynocc.stages import hydra_entry, train_segmenter

    shutil.copytree(tiny_runs[0] / "data", tmp_path / "data")
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    monkeypatch.chdir(tmp_path)
    base = [*TINY, "segmenter.checkpoint_dir=models/seg", "segmenter.metrics_path=metrics/seg.json"]
    train_segmenter.run(compose_conf(base))
    capsys.readouterr()
    with pytest.raises(SystemExit) as exited:
        hydra_entry(
            train_segmenter.run, compose_conf([*base, "segmenter.resume=true", "segmenter.lr=0.5"])
        )
    err = capsys.readouterr().err.strip()
    assert exited.value.code == 3 and len(err.splitlines()) == 1, err
    assert (
        "last.ckpt was written by another configuration" in err and "segmenter.resume=false" in err
    )


# ----------------------------------------------------------------------------- MLflow runs


def test_the_run_of_a_killed_stage_is_marked_killed_at_the_next_start(workdir):
    from mlflow.tracking import MlflowClient

    from dynocc.mlflow_runs import HOST_TAG, PID_TAG, stage_run, tracking_uri

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    with stage_run("simulate", {}) as first:
        pass
    client = MlflowClient(tracking_uri(workdir))
    # What kill -9 leaves: a RUNNING run whose process is gone, and one of a live process
    # (a parallel sweep job) that must stay RUNNING.
    experiment = client.get_run(first.run_id).info.experiment_id
    dead = client.create_run(
        experiment,
        run_name="preprocess",
        tags={HOST_TAG: socket.gethostname(), PID_TAG: str(gone.pid)},
    )
    live = client.create_run(
        experiment,
        run_name="preprocess",
        tags={HOST_TAG: socket.gethostname(), PID_TAG: str(os.getppid())},
    )
    with stage_run("preprocess", {}):
        pass
    assert client.get_run(dead.info.run_id).info.status == "KILLED"
    assert client.get_run(live.info.run_id).info.status == "RUNNING"


def test_sigterm_stops_a_stage_with_status_143_and_a_killed_run(workdir):
    from mlflow.tracking import MlflowClient

    from dynocc.mlflow_runs import tracking_uri

    script = workdir / "stage.py"
    script.write_text(
        "import time\n"
        "from dynocc.mlflow_runs import stage_run\n"
        "with stage_run('simulate', {}):\n"
        "    print('ready', flush=True)\n"
        "    time.sleep(60)\n"
    )
    process = subprocess.Popen(
        [sys.executable, str(script)], cwd=workdir, stdout=subprocess.PIPE, text=True
    )
    assert process.stdout.readline().strip() == "ready"
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=30) == 143
    client = MlflowClient(tracking_uri(workdir))
    (run,) = client.search_runs([client.get_experiment_by_name("dynocc").experiment_id])
    assert run.info.status == "KILLED"
