"""Predictor families as plug-ins: one file per family, registered under
``("family", name)`` in :mod:`dynocc.registry` (``predictor.family`` picks one).

    double_prong.py   the paper's double-prong PredNet (reads the dynamic masks)
    double_prong_flow.py  a double prong whose dynamic prong moves the dynamic layer by a
                      predicted velocity (reads the masks, trains on the stored flow)
    prednet.py        single PredNet (Lotter et al.) on the whole eOGM
    rnn.py            PredRNN++ and MIM, trained with their own MSE protocol

Adding a family is one new file here (a :class:`PredictorFamily` subclass with
``@register("family", "<name>")``) plus its configuration: its network sizes under
``predictor.networks.<name>`` (``conf/predictor/default.yaml``) and its entry in the
``predictors`` table (``conf/predictors/default.yaml``, which the pipeline trains and
evaluates); see ``docs/extending.md``, "A model".
"""

from __future__ import annotations

from typing import Any

from dynocc.errors import ConfigError
from dynocc.lit.families._base import Batch, LossParts, PredictorFamily, target_weighted_mean
from dynocc.registry import available, get


def family_names() -> list[str]:
    """Names of every registered predictor family, sorted."""
    return available("family")


def family_class(name: str) -> type[PredictorFamily]:
    """The family class registered as ``name`` (KeyError naming the known ones)."""
    return get("family", name)


def reads_masks(name: str) -> bool:
    """Whether family ``name`` reads dynamic masks (so a mask source applies to it)."""
    return bool(family_class(name).reads_masks)


def check_families(cfg: Any) -> None:
    """ConfigError naming the key unless every family the configuration names is registered:
    ``predictor.family``, the keys of ``predictor.networks`` and ``predictor.training`` and
    each ``predictors`` entry; an
    entry whose family reads no mask must say ``mask_source: none``."""
    names = family_names()
    if cfg.predictor.family not in names:
        raise ConfigError(f"predictor.family must be one of {names}, got {cfg.predictor.family!r}")
    for section in ("networks", "training"):
        unknown = sorted(set(cfg.predictor[section]) - set(names))
        if unknown:
            raise ConfigError(f"predictor.{section} must have keys among {names}, got {unknown}")
    for key, entry in cfg.predictors.items():
        if entry.family not in names:
            raise ConfigError(
                f"predictors.{key}.family must be one of {names}, got {entry.family!r}"
            )
        if not reads_masks(entry.family) and entry.mask_source != "none":
            raise ConfigError(
                f"predictors.{key}.mask_source must be 'none' ({entry.family} reads no mask), "
                f"got {entry.mask_source!r}"
            )


__all__ = [
    "Batch",
    "PredictorFamily",
    "LossParts",
    "check_families",
    "family_class",
    "family_names",
    "reads_masks",
    "target_weighted_mean",
]
