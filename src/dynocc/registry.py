"""A registry of interchangeable parts by kind and name.

Kinds:
    ``"segmenter_network"``  networks of the static/dynamic segmenter (:mod:`dynocc.models`)
    ``"predictor_network"``  networks of the occupancy predictors (:mod:`dynocc.models`)
    ``"family"``             predictor families: the losses, ``predict_future`` and mask use
                             that :class:`dynocc.lit.predictor.PredictorModule` delegates to
                             (:mod:`dynocc.lit.families`, one file per family; the config's
                             ``predictor.family`` picks one)
    ``"metric"``             occupancy-prediction metrics, every one computed by the
                             evaluation (:mod:`dynocc.metrics.prediction`, one file per metric)
    ``"source"``             data sources: readers of a dataset layout, ``data.source`` picks
                             one (:mod:`dynocc.data.sources`, one file per source)

A part registers itself when its module is imported::

    @register("family", "toy")
    class ToyFamily(PredictorFamily): ...

The built-in parts are imported on the first look-up: every module of the packages named in
``BUILTIN_PACKAGES`` (so a new file in ``dynocc/lit/families/`` is found with no other
change). Imports are by name (importlib), so this module depends on no other of dynocc.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from typing import Any

BUILTIN_PACKAGES: dict[str, tuple[str, ...]] = {
    "segmenter_network": ("dynocc.models",),
    "predictor_network": ("dynocc.models",),
    "family": ("dynocc.lit.families",),
    "metric": ("dynocc.metrics.prediction",),
    "source": ("dynocc.data.sources",),
}

_REGISTRY: dict[str, dict[str, Callable[..., Any]]] = {}
_imported: set[str] = set()


def register(kind: str, name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorator registering a class (or factory) under ``(kind, name)``."""

    def decorator(factory: Callable[..., Any]) -> Callable[..., Any]:
        entries = _REGISTRY.setdefault(kind, {})
        if name in entries and entries[name] is not factory:
            raise ValueError(f"{kind} {name!r} is already registered to {entries[name]!r}")
        entries[name] = factory
        return factory

    return decorator


def unregister(kind: str, name: str) -> None:
    """Remove ``(kind, name)`` (tests that register a temporary part)."""
    _REGISTRY.get(kind, {}).pop(name, None)


def _import_builtin(kind: str) -> None:
    for package_name in BUILTIN_PACKAGES.get(kind, ()):
        if package_name in _imported:
            continue
        package = importlib.import_module(package_name)
        for info in pkgutil.iter_modules(package.__path__):
            if not info.name.startswith("_"):
                importlib.import_module(f"{package_name}.{info.name}")
        _imported.add(package_name)


def available(kind: str) -> list[str]:
    """Names registered under ``kind``, sorted."""
    _import_builtin(kind)
    return sorted(_REGISTRY.get(kind, {}))


def get(kind: str, name: str) -> Callable[..., Any]:
    """The class (or factory) registered as ``(kind, name)``; KeyError naming the known ones."""
    _import_builtin(kind)
    try:
        return _REGISTRY[kind][name]
    except KeyError:
        known = ", ".join(sorted(_REGISTRY.get(kind, {}))) or "none"
        raise KeyError(f"no {kind} named {name!r} (registered: {known})") from None


def build(kind: str, name: str, **kwargs: Any) -> Any:
    """Instantiate the part registered as ``(kind, name)`` with ``kwargs``."""
    return get(kind, name)(**kwargs)


__all__ = ["BUILTIN_PACKAGES", "available", "build", "get", "register", "unregister"]
