"""``reports/results.md``: the tables and figures of one evaluation run as one Markdown page."""

from __future__ import annotations

import platform
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from dynocc.baselines import BASELINE_KINDS
from dynocc.metrics import prediction_metrics
from dynocc.report.tables import (
    MOTION_FORECASTS,
    _read_json,
    motion_table,
    paper_table,
    prediction_table,
    segmentation_section,
)

# Which baselines a learned row is compared with: those that use the same pose information
# (a compensated row: with unseen cells vacuous, with the border extended as its own output
# warp does by default, ``predictor.outside_fill``, and with the vacated footprint at the
# training mean its ``footprint: learned`` starts from).
FAIR_BASELINES = {
    "_ego_planned": (
        "ego_compensated_last_frame",
        "ego_compensated_last_frame_border",
        "ego_compensated_last_frame_border_vacated",
    ),
    "_ego": (
        "constant_velocity_last_frame",
        "constant_velocity_last_frame_border",
        "constant_velocity_last_frame_border_vacated",
    ),
    "": ("last_frame",),  # the paper's implicit setting: no pose at all
}


def fair_baselines(name: str) -> tuple[str, ...]:
    """The trivial baselines that use the same pose information as the learned row ``name``."""
    return next(b for suffix, b in FAIR_BASELINES.items() if name.endswith(suffix))


#: The baselines of each scatter panel: :data:`FAIR_BASELINES`, and beside the
#: constant-velocity ones the baselines that also move other road users (with the same
#: extrapolated ego poses; not in the comparison sentence, which is about ego motion).
PANEL_BASELINES = {
    **FAIR_BASELINES,
    "_ego": FAIR_BASELINES["_ego"] + MOTION_FORECASTS,
}

#: The scatter plot's panels: one per pose setting (a suffix of :data:`FAIR_BASELINES`).
POSE_PANEL_TITLES = {
    "": "implicit (no pose)",
    "_ego": "ego compensated, constant-velocity poses",
    "_ego_planned": "ego compensated, recorded poses",
}


def pose_panels(names: list[str]) -> dict[str, list[str]]:
    """The rows of ``names`` by pose information, one panel of the MSE-against-IS plot
    each (:data:`POSE_PANEL_TITLES`): the learned rows of a setting with the baselines they
    are compared with (:func:`fair_baselines`, and the object baselines of
    :data:`PANEL_BASELINES`); the baselines of no setting go last, under ``"other
    baselines"``. Every row is in exactly one panel; empty panels are left out."""
    panels: dict[str, list[str]] = {title: [] for title in POSE_PANEL_TITLES.values()}
    placed = set()
    for suffix, title in POSE_PANEL_TITLES.items():
        learned = [
            n
            for n in names
            if n not in BASELINE_KINDS
            and next(s for s in FAIR_BASELINES if n.endswith(s)) == suffix
        ]
        panels[title] = learned + [n for n in PANEL_BASELINES[suffix] if n in names]
        placed.update(panels[title])
    panels["other baselines"] = [n for n in names if n not in placed]
    return {title: rows for title, rows in panels.items() if rows}


def comparison_lines(results: dict) -> list[str]:
    """One sentence on how the learned rows compare with the baselines that use the same
    pose information (:func:`fair_baselines`; measured means), then the mask-source
    ordering of the double prong, with standard errors."""
    lines = []
    compared = {}
    for name in [n for n in results if n not in BASELINE_KINDS]:
        fair = [b for b in fair_baselines(name) if b in results]
        if fair:
            compared[name] = {
                metric: all(
                    results[name][metric] is not None
                    and results[b][metric] is not None
                    and results[name][metric] < results[b][metric]
                    for b in fair
                )
                for metric in ("mse", "image_similarity")
            }
    if compared:
        learned = list(compared)
        mse = [n for n in learned if compared[n]["mse"]]
        both = [n for n in mse if compared[n]["image_similarity"]]
        lines += [
            f"Of the {len(learned)} learned rows, {_count(mse, learned)} a lower MSE than "
            f"every baseline with the same pose information and {_count(both, learned)} "
            "also a lower Image Similarity (measured means; the differences are often far "
            "inside the standard errors, as the plot below shows).",
            "",
        ]
    for suffix in ("_ego", "_ego_planned", ""):
        names = [f"double_prong_{m}{suffix}" for m in ("gt", "predicted", "none")]
        if all(n in results for n in names):
            order = sorted(names, key=lambda n: results[n]["mse"])
            cells = ", ".join(
                f"{n} {100 * results[n]['mse']:.4f} ± {100 * (results[n]['mse_se'] or 0):.4f}"
                for n in order
            )
            lines += [f"Mask sources of the double prong by MSE ×1e-2 (best first): {cells}.", ""]
    return lines


def motion_lines(results: dict) -> list[str]:
    """Where every row stands by its mean moving soft-IoU (higher is better; rows without
    one are left out): the rows best first with their means, the learned rows marked, and
    the labelled object baseline against the constant-velocity ego copy."""
    scored = [n for n, r in results.items() if r.get("moving_soft_iou") is not None]
    if not scored:
        return []
    order = sorted(scored, key=lambda n: -results[n]["moving_soft_iou"])
    cells = ", ".join(
        f"{'**' + n + '**' if n not in BASELINE_KINDS else n} {results[n]['moving_soft_iou']:.3f}"
        for n in order
    )
    lines = [
        f"Rows by mean moving soft-IoU (best first; learned rows in bold): {cells}.",
        "",
    ]
    labelled, copy = "constant_velocity_objects_labelled", "constant_velocity_last_frame"
    if all(results.get(n, {}).get("moving_soft_iou_1s") is not None for n in (labelled, copy)):
        a, b = results[labelled]["moving_soft_iou_1s"], results[copy]["moving_soft_iou_1s"]
        lines += [
            f"At 1.0 s the labelled objects moved at their velocity reach a moving soft-IoU of "
            f"{a:.3f}, the last frame moved by the ego motion alone {b:.3f} "
            f"({'higher' if a > b else 'not higher'}: "
            + ("the metric sees the motion)." if a > b else "the metric does not see it here)."),
            "",
        ]
    return lines


#: The mask sources of an ablation, in the order the paper expects them to score (best first).
MASK_ORDER = ("gt", "predicted", "none")


def mask_ablation_lines(predictors: dict, results: dict) -> list[str]:
    """For each family trained with every mask source in the same ego-motion setting (the
    ``predictors`` table), its moving soft-IoU at 1 s and moving MSE per mask source with
    the standard errors, and whether the expected order holds (ground-truth masks >=
    predicted >= none on the soft-IoU, <= on the MSE); ``[]`` when no family has all three."""
    groups: dict[tuple[str, str], dict[str, str]] = {}
    for name, entry in predictors.items():
        if name in results:
            key = (str(entry["family"]), str(entry["ego_motion"]))
            groups.setdefault(key, {})[str(entry["mask_source"])] = name
    lines = []
    for (family, ego_motion), by_source in sorted(groups.items()):
        names = [by_source.get(source) for source in MASK_ORDER]
        rows = [results[n] for n in names if n is not None]
        metrics = ("moving_soft_iou_1s", "moving_mse")
        if len(rows) < len(MASK_ORDER) or any(r.get(m) is None for r in rows for m in metrics):
            continue

        def cell(row: dict, metric: str) -> str:
            se = row.get(f"{metric}_se")
            return f"{row[metric]:.3f}" + (f" ± {se:.3f}" if se is not None else "")

        parts = [
            f"{source} `{n}` {cell(r, metrics[0])} / {cell(r, metrics[1])}"
            for source, n, r in zip(MASK_ORDER, names, rows)
        ]
        iou = [r[metrics[0]] for r in rows]
        mse = [r[metrics[1]] for r in rows]
        holds = iou[0] >= iou[1] >= iou[2] and mse[0] <= mse[1] <= mse[2]
        lines += [
            f"Mask sources of `{family}` ({ego_motion}), moving soft-IoU at 1 s / moving MSE: "
            + "; ".join(parts)
            + ". The expected order (ground-truth masks best, no mask worst, on both) "
            + ("holds." if holds else "does not hold here.")
            + " The differences are to be read against the standard errors.",
            "",
        ]
    return lines


def _count(chosen: list[str], of: list[str]) -> str:
    """``chosen`` of ``of`` in words: "all 3 have", "none has", "2 (a, b) have" or, when
    more than half are chosen, "5 (all but c) have"."""
    if len(chosen) == len(of):
        return f"all {len(of)} have" if len(of) > 1 else "it has"
    if not chosen:
        return "none has"
    verb = "has" if len(chosen) == 1 else "have"
    if 2 * len(chosen) > len(of):
        return f"{len(chosen)} (all but {', '.join(n for n in of if n not in chosen)}) {verb}"
    return f"{len(chosen)} ({', '.join(chosen)}) {verb}"


def render_report(
    cfg: DictConfig,
    results: dict,
    figures: dict[str, Path],
    report_dir: Path,
    inputs: Path,
    curves: list[dict] | None = None,
    motion_labels: bool = True,
    skipped: tuple[str, ...] | list[str] = (),
) -> str:
    """``reports/results.md``: the tables and figures of one evaluation run; the other
    stages' metrics (training times, segmentation) are read under ``inputs``.

    ``curves``: the rows of ``plots/eval_by_horizon.json`` (the motion table's per-step
    columns); ``motion_labels``: whether the store has motion labels (else the motion
    section says why flow EPE is n/a); ``skipped``: the baselines not run for want of them."""
    import os

    def rel(path: Path) -> str:
        return os.path.relpath(path, report_dir)

    trained = [n for n in results if n not in BASELINE_KINDS]
    windows = next(iter(results.values()))["test_windows"] if results else 0
    seconds, steps = {}, {}
    for name in trained:
        saved = _read_json(inputs / cfg.predictor.metrics_dir / "timings" / f"{name}.json")
        if saved:
            seconds[name] = saved["mode1_seconds"] + saved["mode2_seconds"]
        trained_metrics = _read_json(inputs / cfg.predictor.metrics_dir / f"{name}.json") or {}
        counts = [trained_metrics.get(mode, {}).get("steps") for mode in ("mode1", "mode2")]
        if None not in counts:
            steps[name] = sum(counts)
    lines = [
        "# dynocc results",
        "",
        f"Generated by the `evaluate` stage ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"{platform.machine()}, torch {torch.__version__}, {cfg.trainer.num_threads} threads). Data: "
        f"`{cfg.data.source}` ({cfg.data.root}); {windows} non-overlapping test windows of "
        f"{cfg.predictor.window} frames, {cfg.predictor.observed} observed and "
        f"{cfg.predictor.window - cfg.predictor.observed} predicted (0.1 s steps). Means over the "
        "predicted frames with the standard error over test windows. Lower is better; the best of "
        "each column is in bold.",
        "",
        "## Occupancy prediction",
        "",
        prediction_table(
            results, [m for m in prediction_metrics(cfg.evaluate.metrics) if m.group == "occupancy"]
        ),
        "",
    ]
    if seconds:
        lines.append(
            "Training time (mode 1 + mode 2, this machine; optimiser steps): "
            + ", ".join(
                f"{n} {s:.0f} s" + (f" ({steps[n]} steps)" if n in steps else "")
                for n, s in seconds.items()
            )
            + "."
        )
        lines.append("")
    penalty = 2 * cfg.grid.size_cells
    metrics = {m.name: m for m in prediction_metrics(cfg.evaluate.metrics)}
    reference = metrics["image_similarity"].missing_rule == "reference"
    threshold = 2 * penalty if reference else penalty
    if any(
        r["image_similarity"] is not None and r["image_similarity"] >= threshold
        for r in results.values()
    ):
        lines.append(
            (
                f"Image Similarity follows the public Occupancy-Grid-Metrics code behind the "
                f"paper's numbers: each direction of a class that either map lacks costs "
                f"H + W = {penalty} cells, so a class missing from a prediction, or from both "
                f"maps, adds {2 * penalty}. A mean of {2 * penalty} or more means that on "
                "average every predicted frame misses one of the three classes (occupied "
                "p >= 0.85, free p < 0.20) that it or its ground truth lacks."
            )
            if reference
            else (
                f"An Image Similarity of H + W = {penalty} cells or more means a model's "
                "predictions never reached one of the three classes (occupied p >= 0.85, "
                "free p < 0.20) over a whole window: the missing-class penalty (rule `once`)."
            )
        )
        lines.append("")
    lines += comparison_lines(results)
    lines += [
        f"![MSE against Image Similarity]({rel(figures['scatter'])})",
        "",
        "The paper's table (Waymo, full-size models trained on a GPU), for reference:",
        "",
        paper_table(),
        "",
        f"![per-horizon curves]({rel(figures['curves'])})",
        "",
        f"![qualitative]({rel(figures['qualitative'])})",
        "",
        "One test window over time (left to right: the ground truth, the paper's method and "
        "the baseline with the lowest MSE; the observed frames first; the truly moving cells "
        "outlined in yellow on every panel):",
        "",
        f"![test window]({rel(figures['animation'])})",
        "",
        "## Motion",
        "",
        "How the forecasts move other road users, per predicted frame k: the soft-IoU "
        "Σ p·y / (Σ p + Σ y − Σ p·y) of the occupancy probability p with the truly moving "
        "cells, over those cells and the last observed frame's moving cells carried into "
        "frame k by the ego motion alone (where a copy leaves its ghost); the MSE over the "
        "same cells; the PR-AUC of p against the occupied cells the target frame observed; "
        "the end-point error of the forecast flow on the truly moving cells (metres). "
        "Higher is better for the soft-IoU and the AUC, lower for the others; definitions "
        "in the manual's method page, Metrics.",
        "",
        motion_table(results, curves, motion_labels, cfg.data.source, skipped),
        "",
        *motion_lines(results),
        *mask_ablation_lines(OmegaConf.to_container(cfg.predictors), results),
    ]
    if "motion_curves" in figures:
        lines += [f"![per-horizon motion curves]({rel(figures['motion_curves'])})", ""]
    lines += [
        "## Static / dynamic segmentation",
        "",
        segmentation_section(inputs / cfg.paths.metrics),
        "",
    ]
    return "\n".join(lines)
