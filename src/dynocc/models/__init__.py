"""Plain ``nn.Module`` networks and a tiny registry of them by kind and name.

Kinds group interchangeable networks (``"segmenter"``, later ``"predictor"``); a stage picks
one by name from its config::

    @register("segmenter", "salsanext")
    class SalsaNext(nn.Module): ...

    net = build("segmenter", "salsanext", in_channels=6)

Modules here hold no losses, optimisers or metrics (those live in ``dynocc.lit``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

_REGISTRY: dict[str, dict[str, Callable[..., Any]]] = {}


def register(kind: str, name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorator registering a class (or factory) under ``(kind, name)``."""

    def decorator(factory: Callable[..., Any]) -> Callable[..., Any]:
        entries = _REGISTRY.setdefault(kind, {})
        if name in entries and entries[name] is not factory:
            raise ValueError(f"{kind} {name!r} is already registered to {entries[name]!r}")
        entries[name] = factory
        return factory

    return decorator


def available(kind: str) -> list[str]:
    """Names registered under ``kind``, sorted."""
    _import_builtin()
    return sorted(_REGISTRY.get(kind, {}))


def build(kind: str, name: str, **kwargs: Any) -> Any:
    """Instantiate the network registered as ``(kind, name)`` with ``kwargs``."""
    _import_builtin()
    try:
        factory = _REGISTRY[kind][name]
    except KeyError:
        known = ", ".join(sorted(_REGISTRY.get(kind, {}))) or "none"
        raise KeyError(f"no {kind} named {name!r} (registered: {known})") from None
    return factory(**kwargs)


def build_segmenter(name: str, **kwargs: Any) -> Any:
    """``build("segmenter", name, **kwargs)``."""
    return build("segmenter", name, **kwargs)


def _import_builtin() -> None:
    # Importing the modules runs their @register decorators.
    from dynocc.models import double_prong, mim, prednet, predrnnpp, salsanext  # noqa: F401


__all__ = ["available", "build", "build_segmenter", "register"]
