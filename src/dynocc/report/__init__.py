"""What ``reports/results.md`` and the README's headline table show, from the results of
the ``evaluate`` stage (:mod:`dynocc.stages.evaluate`, which runs the evaluation).

    tables.py    the Markdown tables: the models' (``LABELS``), the motion table, the paper's
                 (``PAPER``), segmentation
    figures.py   the per-horizon curves (occupancy and motion metrics), the MSE-against-IS
                 scatter plot, the qualitative figure and the window animation
    results.py   ``render_report``: the whole ``reports/results.md`` page
    readme.py    the README's headline table (from ``metrics/headline.json``) and its CLI

The names below are re-exported lazily, so that ``python -m dynocc.report.readme`` imports
neither torch nor matplotlib. Nothing here imports :mod:`dynocc.stages`.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "LABELS": "tables",
    "model_label": "tables",
    "PAPER": "tables",
    "paper_table": "tables",
    "prediction_table": "tables",
    "motion_table": "tables",
    "segmentation_section": "tables",
    "FIGURE_NAME": "figures",
    "PLOT_NAME": "figures",
    "MOTION_PLOT_NAME": "figures",
    "draw_figures": "figures",
    "render_report": "results",
    "README_BEGIN": "readme",
    "README_END": "readme",
    "headline_block": "readme",
    "readme_with_headline": "readme",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
