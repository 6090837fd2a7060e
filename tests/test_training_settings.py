"""Per-stage and per-mode training settings, checked with the config and read by the stages:
``segmenter.precision`` and ``predictor.mode<m>.full_weight``."""

from __future__ import annotations

import pytest

from dynocc.config import ConfigError, validate_config
from dynocc.config.compose import compose_conf


@pytest.mark.parametrize("value", ["bf16", "64-true", "fp32"])
def test_a_segmenter_precision_lightning_would_not_train_in_is_refused_naming_the_key(value):
    with pytest.raises(ConfigError, match=r"segmenter\.precision"):
        validate_config(compose_conf([f"segmenter.precision={value}"]))


@pytest.mark.parametrize("value", ["null", "32-true", "bf16-mixed"])
def test_null_and_lightnings_precisions_are_accepted_for_the_segmenter(value):
    cfg = validate_config(compose_conf([f"segmenter.precision={value}"]))
    assert cfg.segmenter.precision == (None if value == "null" else value)


def test_a_negative_mode_full_weight_is_refused_naming_the_mode():
    with pytest.raises(ConfigError, match=r"predictor\.mode2\.full_weight"):
        validate_config(compose_conf(["predictor.mode2.full_weight=-1"]))


def test_each_mode_trains_with_its_own_full_weight_or_the_sections():
    """``build_module``: a mode's ``full_weight`` replaces ``predictor.full_weight`` in that
    mode only; null keeps the section's (and a family's training overrides merge into it)."""
    from dynocc.stages.train_predictor import build_module, with_family_training

    family = "predictor.training.double_prong_flow"
    cfg = with_family_training(
        validate_config(
            compose_conf(
                [
                    "predictor.family=double_prong_flow",
                    "predictor.ego_motion=compensated",
                    f"{family}.full_weight=0.25",
                    f"{family}.mode2.full_weight=3.0",
                ]
            )
        )
    )
    assert cfg.predictor.mode1.full_weight is None and cfg.predictor.mode2.full_weight == 3.0
    assert build_module(cfg, 1).hparams.full_weight == 0.25
    assert build_module(cfg, 2).hparams.full_weight == 3.0
