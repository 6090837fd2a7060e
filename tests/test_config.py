"""The configuration: params.yaml is the composition of conf/, every value has its one home
in conf/ (the schema holds types and checks only), and schema errors name the bad key."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml
from omegaconf import MISSING

from dynocc.config import ConfigError, validate_config
from dynocc.config.compose import compose_conf, composed_params, unknown_override

REPO_ROOT = Path(__file__).resolve().parents[1]
CONF = REPO_ROOT / "conf"


def test_params_yaml_is_the_composition_of_conf():
    committed = yaml.safe_load((REPO_ROOT / "params.yaml").read_text())
    assert committed == composed_params(), "params.yaml is stale: run `make params`"


def test_default_config_validates():
    cfg = validate_config(compose_conf())
    assert cfg.grid.size_cells == 128
    assert cfg.grid.resolution_m == pytest.approx(1 / 3)
    assert cfg.data.source == "sim"


@pytest.mark.parametrize(
    ("experiment", "key", "value"),
    [
        ("paper", "segmenter.width", 1.0),
        ("paper", "data.sim.lidar.azimuth_steps", 2650),
        ("tiny", "predictor.window", 4),
        ("tiny", "data.sim.num_segments", 3),
        ("cpu_long", "segmenter.max_epochs", 36),
        ("cpu_long", "predictor.max_windows", None),
    ],
)
def test_each_experiment_composes_validates_and_overrides(experiment, key, value):
    cfg = validate_config(compose_conf([f"experiment={experiment}"]))
    node = cfg
    for part in key.split("."):
        node = node[part]
    assert node == value


def test_the_paper_experiment_adds_the_implicit_rows_to_the_table():
    default = set(composed_params()["predictors"])
    paper = set(composed_params(["experiment=paper"])["predictors"])
    assert default < paper
    implicit = {
        "double_prong_predicted",
        "double_prong_gt",
        "double_prong_none",
        "predrnnpp",
        "mim",
        "prednet",
    }
    paper_ablation = {"double_prong_gt_ego", "double_prong_none_ego"}
    assert implicit | paper_ablation == paper - default


def test_the_long_run_adds_the_paper_familys_mask_ablation_and_the_implicit_rows():
    default = set(composed_params()["predictors"])
    long_run = set(composed_params(["experiment=cpu_long"])["predictors"])
    implicit = {"double_prong_predicted", "prednet"}
    assert {"double_prong_gt_ego", "double_prong_none_ego"} | implicit == long_run - default
    assert all(composed_params()["predictors"][n]["ego_motion"] == "compensated" for n in default)
    assert {"double_prong_flow_gt_ego", "double_prong_flow_none_ego"} <= default


def test_each_top_level_section_has_its_home_in_a_group_of_conf():
    """The rule conf/config.yaml states: the key X of the composition lives in conf/X/
    (picked in the defaults list); the root file holds only the defaults, `seed` and `hydra`."""
    root = yaml.safe_load((CONF / "config.yaml").read_text())
    assert set(root) == {"defaults", "seed", "hydra"}
    chosen = {
        group: choice
        for entry in root["defaults"]
        if isinstance(entry, dict)
        for group, choice in entry.items()
    }
    for section in set(composed_params()) - {"seed"}:
        assert (CONF / section / f"{chosen[section]}.yaml").is_file(), section


@pytest.mark.parametrize(
    "removed", ["seed", "predictor.window", "predictors", "data.sim.world.warmup_s", "tracking"]
)
def test_a_key_conf_leaves_unset_is_named_not_filled_in(removed):
    """The schema has no defaults to fall back on, not even the simulator's own."""
    pattern = removed.replace(".", r"\.")
    with pytest.raises(ConfigError, match=rf"'{pattern}': not set"):
        validate_config(compose_conf([f"~{removed}"]))


def test_the_schema_holds_no_values():
    """Every field of the schema's own dataclasses is MISSING (a nested section: an empty
    instance of its dataclass); the value of each key is in conf/ only."""
    from dynocc.config import sections_data, sections_models
    from dynocc.config.schema import RootConfig

    owned = [RootConfig] + [
        obj
        for module in (sections_data, sections_models)
        for obj in vars(module).values()
        if dataclasses.is_dataclass(obj) and obj.__module__ == module.__name__
    ]
    # Reader options and where frames come from: the data sources' own schema.
    owned = [c for c in owned if c.__name__ not in {"DataConfig", "SourcesDataConfig"}]
    assert len(owned) > 10
    for cls in owned:
        for f in dataclasses.fields(cls):
            if f.default_factory is not dataclasses.MISSING:
                assert dataclasses.is_dataclass(f.default_factory), (cls.__name__, f.name)
            else:
                assert f.default is MISSING, (cls.__name__, f.name, f.default)


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("grid.resolution_m=-0.5", "grid.resolution_m"),
        ("grid.size_cells=0", "grid.size_cells"),
        ("data.sim.lidar.num_beams=-3", "num_beams"),
        ("data.sim.frames_per_segment=0", "data.sim.frames_per_segment"),
        ("data.source=nuscenes", "data.source"),
        ("grid.resolution_m=abc", "grid.resolution_m"),
        ("+evaluate.headline.iou={dp_ego: double_prong_predicted_ego}", "evaluate.headline"),
        ("predictor.outside_fill=mirror", "predictor.outside_fill"),
        ("evaluate.baselines=[last_frame_border]", "evaluate.baselines"),
        ("evaluate.baselines=[last_frame_vacated]", "evaluate.baselines"),
        ("segmenter.select_on=loss", "segmenter.select_on"),
        ("predictor.prediction_error=huber", "predictor.prediction_error"),
        ("segmenter_ablation.select_on=iou_static", "segmenter_ablation.select_on"),
        ("predictor.mode1.lr=0", "predictor.mode1.lr"),
        ("predictors.prednet_ego.mask_source=lidar", "predictors.prednet_ego.mask_source"),
    ],
)
def test_bad_value_is_named(override, named):
    with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
        validate_config(compose_conf([override]))


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match=r"grid\.resolution_mm"):
        validate_config(compose_conf(["+grid.resolution_mm=0.3"]))


def test_a_key_of_a_group_overrides_by_name_and_a_misspelt_one_is_named():
    """`dvc exp run -S predictor.window=8` and `python pipelines/<stage>.py predictor.window=8`
    override one key of a section that lives in its own group file."""
    assert composed_params(["predictor.window=8"])["predictor"]["window"] == 8
    assert unknown_override(["predictor.window=8", "experiment=tiny"]) is None
    message = unknown_override(["predictor.windw=8"])
    assert message is not None and "did you mean predictor.window" in message


def test_a_misspelt_headline_row_is_named():
    from dynocc.stages.evaluate import check_headline, headline_rows

    cfg = validate_config(compose_conf([]))
    check_headline(cfg.evaluate.headline, headline_rows(cfg))  # the committed one is fine
    assert "double_prong_predicted_ego_planned" in headline_rows(cfg)
    with pytest.raises(ConfigError, match=r"\['last_frme'\]"):
        check_headline({"mse": {"last": "last_frme"}}, headline_rows(cfg))
