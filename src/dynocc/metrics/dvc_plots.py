"""The top-level ``plots`` of ``dvc.yaml`` (what ``dvc plots show`` draws): one per-horizon
curve per prediction metric that has one (``per_horizon``), generated from the registry
(:func:`prediction_metrics`), since DVC expands ``foreach`` in stages only and a plot must be
written out one by one.

    python -m dynocc.metrics.dvc_plots --write   rewrite the block in dvc.yaml (make params)
    python -m dynocc.metrics.dvc_plots --check   exit 1 when the block is not the generated one

The block is the top-level ``plots:`` key with the comment lines right above it; the rest of
``dvc.yaml`` is left as it is. Each plot reads the long table ``plots/eval_by_horizon.json``
that the ``evaluate`` stage writes, one line per model (the ``by_model`` template colours the
lines by its ``model`` column, so the list of models lives only in ``params.yaml``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dynocc.metrics.prediction import prediction_metrics

CURVES = "plots/eval_by_horizon.json"
COMMENT = """\
# Per-horizon curves of every model (`dvc plots show`), one per prediction metric that has
# one: one line per model, from the long table the evaluate stage writes (the `by_model`
# template colours the lines by its `model` column, so the list of models lives only in
# params.yaml).
# Generated from the metric registry by `make params` (python -m dynocc.metrics.dvc_plots).
"""


def plots_block(metrics=None) -> str:
    """The YAML text of the top-level ``plots`` key (with its comment) for the ``metrics``
    with a per-horizon curve (default: every registered one, in table order)."""
    metrics = prediction_metrics() if metrics is None else metrics
    lines = [COMMENT.rstrip("\n"), "plots:"]
    for metric in (m for m in metrics if m.per_horizon):
        lines += [
            f"  - eval_{metric.name}_by_horizon:",
            "      template: by_model",
            f"      title: {metric.description} by horizon, one line per model",
            "      x_label: seconds ahead",
            f"      y_label: {metric.label}",
            "      x: seconds",
            "      y:",
            f"        {CURVES}: {metric.name}",
        ]
    return "\n".join(lines) + "\n"


def with_plots_block(text: str, block: str) -> str:
    """``text`` (a ``dvc.yaml``) with its top-level ``plots`` key, and the comment lines
    right above it, replaced by ``block`` (appended when it has none)."""
    lines = text.splitlines(keepends=True)
    starts = [i for i, line in enumerate(lines) if line.rstrip() == "plots:"]
    if not starts:
        return text.rstrip("\n") + "\n\n" + block
    start = end = starts[0]
    while start > 0 and lines[start - 1].startswith("#"):
        start -= 1
    end += 1
    while end < len(lines) and (not lines[end].strip() or lines[end][0] in " #-"):
        end += 1
    while end > starts[0] + 1 and not lines[end - 1].strip():  # keep the blank lines after
        end -= 1
    return "".join(lines[:start]) + block + "".join(lines[end:])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dvc-yaml", type=Path, default=Path("dvc.yaml"))
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--write", action="store_true", help="rewrite the block in place")
    action.add_argument("--check", action="store_true", help="exit 1 if it is out of date")
    args = parser.parse_args(argv)
    text = args.dvc_yaml.read_text()
    generated = with_plots_block(text, plots_block())
    if args.check:
        if generated != text:
            print(f"{args.dvc_yaml}: the plots block is out of date: run `make params`")
            return 1
        return 0
    if generated != text:
        from dynocc import io

        io.write_text(args.dvc_yaml, generated)
    return 0


if __name__ == "__main__":
    sys.exit(main())
