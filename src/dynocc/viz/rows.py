"""How the report's figures group and draw the rows of ``metrics/eval.json``.

A *row* is one evaluated model or baseline (``double_prong_predicted_ego``, ``last_frame``).
Learned rows are grouped by their family (``families``: row -> the predictor family that
trained it, as the ``evaluate`` stage knows it): :data:`PAPER_FAMILY` (the paper's method)
or another family; baselines are the rows of :data:`dynocc.baselines.BASELINE_KINDS`.

Every figure draws a row the same way (:func:`row_styles`): a learned row's colour is that
of its entry (the row without its ego-motion suffix, so ``prednet``, ``prednet_ego`` and
``prednet_ego_planned`` share one colour), its line style and marker tell the ego-motion
setting; a baseline is grey, its shade telling the motion (none, constant velocity,
recorded poses, other road users moved) and its line style and marker the fill of unseen
cells, or, for the baselines that move other road users, where their objects come from
(:data:`BASELINE_OBJECT_STYLES`).
"""

from __future__ import annotations

from dataclasses import dataclass

from dynocc.baselines import BASELINE_KINDS, baseline_settings

PAPER_FAMILY = "double_prong"
#: The row shown as the paper's method, the first of these that was evaluated.
PAPER_ROWS = ("double_prong_predicted_ego", "double_prong_predicted")

GROUP_TITLES = {
    "paper": "the paper's method (double prong)",
    "other": "other families",
    "baselines": "baselines",
}

# Ego-motion settings of a learned row by suffix (longest first): line style, marker, text.
SETTINGS = (
    ("_ego_planned", ":", "^", "ego compensated, recorded poses"),
    ("_ego", "--", "s", "ego compensated, constant-velocity poses"),
    ("", "-", "o", "implicit (the paper's)"),
)
# Baselines: grey by motion, line style and marker by the fill of unseen cells.
BASELINE_GREYS = {
    "last_frame": "0.05",
    "constant_velocity_last_frame": "0.4",
    "ego_compensated_last_frame": "0.65",
    "constant_velocity_objects": "0.25",
}
# The baselines that move other road users share one motion and fill: line style and marker
# by where their objects and velocities come from (dash-dot the predicted masks' centroids,
# long dash-dot their registration, dash-dot-dot the labels).
BASELINE_OBJECT_STYLES = {
    "constant_velocity_objects": ("-.", "v"),
    "constant_velocity_objects_registered": ((0, (6, 2, 1, 2)), "^"),
    "constant_velocity_objects_labelled": ((0, (4, 1.5, 1, 1.5, 1, 1.5)), "P"),
}
BASELINE_FILLS = {  # (outside, vacated) -> line style, marker
    ("vacuous", False): ("-", "o"),
    ("border", False): ("--", "s"),
    ("border", True): (":", "D"),
}
# Distinct colours for the learned entries (matplotlib's tab10 without its grey).
PALETTE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#bcbd22",
    "#17becf",
)


@dataclass(frozen=True)
class RowStyle:
    """How one row is drawn: ``group`` (a key of :data:`GROUP_TITLES`), a matplotlib
    ``colour``, ``linestyle`` and ``marker``."""

    group: str
    colour: str
    linestyle: str | tuple  # a matplotlib line style: a name or (offset, dash pattern)
    marker: str


def entry_of(name: str) -> str:
    """The row without its ego-motion suffix (``prednet_ego_planned`` -> ``prednet``)."""
    suffix = next(s for s, *_ in SETTINGS if name.endswith(s))
    return name.removesuffix(suffix) if suffix else name


def setting_of(name: str) -> tuple[str, str, str]:
    """``(line style, marker, description)`` of a learned row's ego-motion setting."""
    return next(rest for suffix, *rest in SETTINGS if name.endswith(suffix))


def group_of(name: str, families: dict[str, str]) -> str:
    """``"baselines"`` for a baseline, ``"paper"`` for a row of :data:`PAPER_FAMILY`,
    ``"other"`` for any other learned row (a row missing from ``families`` included)."""
    if name in BASELINE_KINDS:
        return "baselines"
    return "paper" if families.get(name) == PAPER_FAMILY else "other"


def row_groups(names: list[str], families: dict[str, str]) -> dict[str, list[str]]:
    """The non-empty groups in the order of :data:`GROUP_TITLES`, each with its rows in
    the order of ``names``; every row is in exactly one group."""
    groups: dict[str, list[str]] = {g: [] for g in GROUP_TITLES}
    for name in names:
        groups[group_of(name, families)].append(name)
    return {g: rows for g, rows in groups.items() if rows}


def row_styles(names: list[str], families: dict[str, str]) -> dict[str, RowStyle]:
    """The style of each row of ``names``; entries get the colours of :data:`PALETTE` in
    the order they first appear, so the same results give the same colours everywhere."""
    colours: dict[str, str] = {}
    styles = {}
    for name in names:
        group = group_of(name, families)
        if group == "baselines":
            motion, outside, vacated = baseline_settings(name)
            linestyle, marker = BASELINE_OBJECT_STYLES.get(name, BASELINE_FILLS[(outside, vacated)])
            styles[name] = RowStyle(group, BASELINE_GREYS[motion], linestyle, marker)
            continue
        entry = entry_of(name)
        if entry not in colours:
            colours[entry] = PALETTE[len(colours) % len(PALETTE)]
        linestyle, marker, _ = setting_of(name)
        styles[name] = RowStyle(group, colours[entry], linestyle, marker)
    return styles


def best_row(results: dict, names) -> str | None:
    """The row of ``names`` with the lowest MSE in ``results`` (None when none has one)."""
    scored = [n for n in names if n in results and results[n].get("mse") is not None]
    return min(scored, key=lambda n: results[n]["mse"]) if scored else None


def chosen_rows(results: dict, families: dict[str, str]) -> dict[str, str]:
    """The rows a figure shows, of those evaluated, by role: ``paper`` (the first of
    :data:`PAPER_ROWS`, else the best row of :data:`PAPER_FAMILY`), or ``learned`` (the
    best learned row) when no row is of the paper's family; ``other`` (the best row of
    another family) and ``baseline`` (the best baseline). "Best" is the lowest MSE; a role
    without a candidate is left out."""
    learned = [n for n in results if n not in BASELINE_KINDS]
    paper = next((n for n in PAPER_ROWS if n in results), None)
    paper = paper or best_row(results, [n for n in learned if families.get(n) == PAPER_FAMILY])
    lead = {"paper": paper} if paper else {"learned": best_row(results, learned)}
    shown = next(iter(lead.values()))
    chosen = {
        **lead,
        "other": best_row(
            results, [n for n in learned if families.get(n) != PAPER_FAMILY and n != shown]
        ),
        "baseline": best_row(results, [n for n in results if n in BASELINE_KINDS]),
    }
    return {role: name for role, name in chosen.items() if name is not None}
