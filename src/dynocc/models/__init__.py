"""Plain ``nn.Module`` networks, registered by kind and name in :mod:`dynocc.registry`.

Kinds group interchangeable networks (``"segmenter_network"``, ``"predictor_network"``); a stage picks one
by name from its config::

    @register("segmenter_network", "salsanext")
    class SalsaNext(nn.Module): ...

    net = build("segmenter_network", "salsanext", in_channels=6)

Modules here hold no losses, optimisers or metrics (those live in ``dynocc.lit``).
"""

from __future__ import annotations

from typing import Any

from dynocc.registry import available, build, register


def build_segmenter(name: str, **kwargs: Any) -> Any:
    """``build("segmenter_network", name, **kwargs)``."""
    return build("segmenter_network", name, **kwargs)


def count_parameters(module: Any, trainable_only: bool = True) -> int:
    """Number of (trainable) parameters of an ``nn.Module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


__all__ = ["available", "build", "build_segmenter", "count_parameters", "register"]
