"""The configuration: params.yaml in step with conf/, schema errors name the bad key."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from dynocc.config import ConfigError, validate_config
from dynocc.config.compose import compose_conf, composed_params

REPO_ROOT = Path(__file__).resolve().parents[1]


def test_params_yaml_is_the_composition_of_conf():
    committed = yaml.safe_load((REPO_ROOT / "params.yaml").read_text())
    assert committed == composed_params(), "params.yaml is stale: run `make params`"


def test_default_config_validates():
    cfg = validate_config(compose_conf())
    assert cfg.grid.size_cells == 128
    assert cfg.grid.resolution_m == pytest.approx(1 / 3)
    assert cfg.data.source == "sim"


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("grid.resolution_m=-0.5", "grid.resolution_m"),
        ("grid.size_cells=0", "grid.size_cells"),
        ("data.sim.lidar.num_beams=-3", "num_beams"),
        ("data.sim.frames_per_segment=0", "data.sim.frames_per_segment"),
        ("data.source=nuscenes", "data.source"),
        ("grid.resolution_m=abc", "grid.resolution_m"),
        ("+evaluate.headline.iou={dp: double_prong_predicted}", "evaluate.headline"),
        ("predictor.outside_fill=mirror", "predictor.outside_fill"),
        ("evaluate.baselines=[last_frame_border]", "evaluate.baselines"),
        ("evaluate.baselines=[last_frame_vacated]", "evaluate.baselines"),
        ("segmenter.select_on=loss", "segmenter.select_on"),
        ("predictor.prediction_error=huber", "predictor.prediction_error"),
        ("segmenter_ablation.select_on=iou_static", "segmenter_ablation.select_on"),
    ],
)
def test_bad_value_is_named(override, named):
    with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
        validate_config(compose_conf([override]))


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match=r"grid\.resolution_mm"):
        validate_config(compose_conf(["+grid.resolution_mm=0.3"]))


def test_schema_defaults_match_conf_except_the_demo_sensor():
    """One set of defaults: the dataclasses mirror conf/, except the demo's smaller sensor
    (the LidarConfig default is Waymo's 2650 azimuth steps, the demo uses 1024)."""
    from omegaconf import OmegaConf

    from dynocc.config.schema import RootConfig

    schema = OmegaConf.to_container(OmegaConf.structured(RootConfig), resolve=True)
    conf = composed_params()
    assert schema["data"]["sim"]["lidar"].pop("azimuth_steps") == 2650
    assert conf["data"]["sim"]["lidar"].pop("azimuth_steps") == 1024

    def same(a, b):
        if isinstance(a, dict):
            return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        if isinstance(a, list):
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        return a == pytest.approx(b) if isinstance(a, float) else a == b

    assert same(schema, conf)


def test_a_misspelt_headline_row_is_named():
    from dynocc.stages.evaluate import check_headline, headline_rows

    cfg = validate_config(compose_conf([]))
    check_headline(cfg.evaluate.headline, headline_rows(cfg))  # the committed one is fine
    assert "double_prong_predicted_ego_planned" in headline_rows(cfg)
    with pytest.raises(ConfigError, match=r"\['last_frme'\]"):
        check_headline({"mse": {"last": "last_frme"}}, headline_rows(cfg))
