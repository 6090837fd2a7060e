"""``dvc.yaml`` itself, as DVC reads it (its own parser resolves the ``foreach`` entries),
checked against the configuration: each stage's ``params`` are keys of the composition, cover
the sections its stage module reads, and (for the predictors) no more than each one reads."""

from __future__ import annotations

import ast
import dataclasses
import re
import shlex
from pathlib import Path

import pytest

from dynocc.config.sections_models import PredictorConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
# Sections no stage lists: where files are (dvc.yaml names the files themselves as deps and
# outs) and the MLflow run tracking (which changes no output).
NOT_PARAMS = {"paths", "tracking"}
# Set on each train_predictor command line from its `predictors` entry, so not deps.
SET_BY_THE_COMMAND = {"family", "mask_source", "ego_motion", "name"}


@pytest.fixture(scope="module")
def index():
    from dvc.repo import Repo

    repo = Repo(str(REPO_ROOT))
    try:
        yield repo.index
    finally:
        repo.close()


def _params(stage) -> set[str]:
    from dvc.dependency.param import ParamsDependency

    return {p for d in stage.deps if isinstance(d, ParamsDependency) for p in (d.params or [])}


def _stages_reading(index, key: str) -> set[str]:
    """Stages whose params include ``key`` or a group above it."""
    return {
        stage.addressing
        for stage in index.stages
        if any(key == p or key.startswith(p + ".") for p in _params(stage))
    }


def _affected(index, key: str) -> set[str]:
    """The stages a change of ``key`` re-runs: those that read it, and everything
    downstream of them in DVC's graph."""
    import networkx as nx

    direct = {s for s in index.stages if s.addressing in _stages_reading(index, key)}
    graph = index.graph  # edges point from a stage to the stages it depends on
    downstream = set()
    for stage in direct:
        downstream |= {s.addressing for s in nx.ancestors(graph, stage)}
    return {s.addressing for s in direct} | downstream


def test_every_stage_param_is_a_key_of_params_yaml(index):
    """`dvc exp run -S` never edits dvc.yaml: every stage's params (as DVC resolves them,
    ``foreach`` entries included) must name real keys."""
    import yaml

    params = yaml.safe_load((REPO_ROOT / "params.yaml").read_text())
    for stage in index.stages:
        for key in _params(stage):
            node = params
            for part in key.split("."):
                assert isinstance(node, dict) and part in node, (stage.addressing, key)
                node = node[part]


def _covered(read: str, params: set[str]) -> bool:
    """Whether a stage listing ``params`` re-runs when the key ``read`` changes: it lists the
    key, a section above it, or (for a whole section the code hands on) keys below it."""
    return any(read == p or read.startswith(p + ".") or p.startswith(read + ".") for p in params)


def _config_reads(module: Path) -> set[str]:
    """The keys ``module`` reads as ``cfg.<section>[.<key>]`` (its stage function's argument),
    the longest chains only, at most two levels deep."""
    tree = ast.parse(module.read_text())
    nodes = list(ast.walk(tree))
    inner = {id(n.value) for n in nodes if isinstance(n, ast.Attribute)}
    methods = {id(n.func) for n in nodes if isinstance(n, ast.Call)}  # cfg.x.items(): x
    reads = set()
    for node in nodes:
        if not isinstance(node, ast.Attribute) or id(node) in inner:
            continue
        chain = [] if id(node) not in methods else None
        while isinstance(node, ast.Attribute):
            chain = [] if chain is None else [node.attr, *chain]
            node = node.value
        if isinstance(node, ast.Name) and node.id == "cfg" and chain:
            reads.add(".".join(chain[:2]))
    return reads


def test_each_stage_lists_the_sections_its_stage_module_reads(index):
    """The stage module that a stage's script runs (``pipelines/<name>.py`` calls
    ``dynocc.stages.<name>.run``) reads no section its ``params`` leave out. A key that the
    command line sets (``predictor.family=...``) is part of the command, which DVC tracks."""
    for stage in index.stages:
        script = re.match(r"python pipelines/(\w+)\.py", stage.cmd)
        assert script, stage.addressing
        module = REPO_ROOT / "src" / "dynocc" / "stages" / f"{script.group(1)}.py"
        set_by_command = {arg.split("=", 1)[0] for arg in shlex.split(stage.cmd) if "=" in arg[1:]}
        params = _params(stage) | set_by_command
        reads = {r for r in _config_reads(module) if r.split(".")[0] not in NOT_PARAMS}
        missing = {r for r in reads if not _covered(r, params)}
        assert not missing, (stage.addressing, sorted(missing))


def test_each_key_a_command_line_interpolates_is_a_param_of_its_stage():
    """A ``${section.key}`` in a stage's ``cmd`` (the ablation's budget) is passed to the
    stage's code, so the stage lists it."""
    import yaml

    stages = yaml.safe_load((REPO_ROOT / "dvc.yaml").read_text())["stages"]
    for name, stage in stages.items():
        body = stage.get("do", stage)
        if {"params.yaml": None} in body.get("params", []):
            continue  # every parameter (check_config)
        params = set(body.get("params", []))
        for ref in re.findall(r"\$\{([^}]+)\}", body["cmd"]):
            if ref in {"hydra_args", "key"} or ref.startswith("item."):
                continue
            assert _covered(ref, params), (name, ref)


def test_each_predictor_stage_depends_on_every_predictor_key_it_reads(index):
    read = {f.name for f in dataclasses.fields(PredictorConfig)} - SET_BY_THE_COMMAND
    for stage in index.stages:
        if not stage.addressing.startswith("train_predictor@"):
            continue
        params = _params(stage)
        assert "predictor" not in params, "not the whole group"
        for section in ("networks", "training"):
            own = [p for p in params if p.startswith(f"predictor.{section}")]
            assert len(own) == 1, (stage.addressing, own)
        missing = {k for k in read - {"networks", "training"} if f"predictor.{k}" not in params}
        assert not missing, (stage.addressing, missing)


def test_one_family_network_re_runs_that_family_and_evaluate_only(index):
    assert _affected(index, "predictor.networks.prednet") == {
        "train_predictor@prednet_ego",
        "evaluate",
    }
    assert _affected(index, "predictor.networks.mim") == {"train_predictor@mim_ego", "evaluate"}
    # A setting every predictor reads re-runs all of them, and nothing upstream.
    every = _affected(index, "predictor.batch_size")
    assert every == {
        s.addressing for s in index.stages if s.addressing.startswith("train_predictor@")
    } | {"evaluate"}


def test_evaluate_depends_on_the_training_windows_the_vacated_baselines_read(index):
    """The ``*_border_vacated`` baselines estimate their constant from the training windows
    of the ``predictor`` section: a change of those windows re-runs evaluate."""
    (evaluate,) = [s for s in index.stages if s.addressing == "evaluate"]
    params = _params(evaluate)
    for key in (
        "store_dir",
        "window",
        "observed",
        "require_dynamic",
        "train_stride",
        "max_windows",
    ):
        assert f"predictor.{key}" in params, key
    assert "evaluate" in _affected(index, "predictor.max_windows")
