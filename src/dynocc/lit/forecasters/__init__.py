"""Predictor families as plug-ins: one file per family, registered under
``("forecaster", name)`` in :mod:`dynocc.registry` (``predictor.model`` picks one).

    double_prong.py   the paper's double-prong PredNet (reads the dynamic masks)
    prednet.py        single PredNet (Lotter et al.) on the whole eOGM
    rnn.py            PredRNN++ and MIM, trained with their own MSE protocol

Adding a family is one new file here (a :class:`ForecasterFamily` subclass with
``@register("forecaster", "<name>")``) plus its network sizes under
``predictor.networks.<name>`` in ``conf/config.yaml``; see the README, "Adding a model".
"""

from __future__ import annotations

from dynocc.lit.forecasters._family import Batch, ForecasterFamily, LossParts
from dynocc.registry import available, get


def family_names() -> list[str]:
    """Names of every registered predictor family, sorted."""
    return available("forecaster")


def family_class(name: str) -> type[ForecasterFamily]:
    """The family class registered as ``name`` (KeyError naming the known ones)."""
    return get("forecaster", name)


def reads_masks(name: str) -> bool:
    """Whether family ``name`` reads dynamic masks (so a mask source applies to it)."""
    return bool(family_class(name).reads_masks)


__all__ = ["Batch", "ForecasterFamily", "LossParts", "family_class", "family_names", "reads_masks"]
