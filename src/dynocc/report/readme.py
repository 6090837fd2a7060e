"""The README's headline table, generated from ``metrics/headline.json`` (``make results``).

``python -m dynocc.report.readme --readme README.md --headline metrics/headline.json
--params params.yaml`` replaces the text between :data:`README_BEGIN` and :data:`README_END`
of the README with :func:`headline_block`: one row per model of ``evaluate.headline``, one
column per metric, and the segmenter's test dynamic IoU. Only numbers that a re-run of the
pipeline reproduces exactly go into the block (no latencies, timings or dates), so the README
stays unchanged when the metrics do not change. The full table is ``reports/results.md``.
"""

from __future__ import annotations

from pathlib import Path

from dynocc import io

README_BEGIN = "<!-- headline:begin (generated from metrics/headline.json by `make results`) -->"
README_END = "<!-- headline:end -->"
MAX_ROWS = 10

# Metrics that a re-run does not reproduce (wall-clock measurements): never in the README.
UNREPRODUCIBLE = {"latency_ms"}
# Scalar entries of metrics/headline.json -> the sentence that names them.
SCALARS = {"seg_iou_dyn": "SalsaNext's test dynamic IoU over occupied cells"}


def metric_columns() -> dict[str, tuple[str, float, int]]:
    """``{short name in evaluate.headline: (column heading, scale, decimals)}`` of every
    registered prediction metric (:mod:`dynocc.metrics.prediction`), so that a new metric
    plug-in shows in the README's table as it does in the report's."""
    from dynocc.metrics.prediction import prediction_metrics

    return {
        (m.short_name or m.name): (m.table_label or m.label or m.name, m.scale, m.digits)
        for m in prediction_metrics()
    }


def higher_is_better_metrics() -> set[str]:
    """The short names of the registered metrics for which higher is better (the soft-IoUs,
    the PR-AUC), so the block says which of its columns read the other way."""
    from dynocc.metrics.prediction import prediction_metrics

    return {(m.short_name or m.name) for m in prediction_metrics() if m.higher_is_better}


def _format(value: float, scale: float, digits: int) -> str:
    return f"{value * scale:.{digits}f}"


def headline_block(
    headline: dict,
    rows: dict[str, dict[str, str]] | None = None,
    report: str = "reports/results.md",
    columns: dict[str, tuple[str, float, int]] | None = None,
) -> str:
    """The Markdown of the README's headline block.

    Args:
        headline: ``metrics/headline.json``: ``{metric: {column: value}}`` and scalars such
            as ``seg_iou_dyn``.
        rows: ``evaluate.headline`` (``{metric: {column: model or baseline name}}``), which
            names each column's row; without it a row is labelled by its column key.
        report: the link to the full generated table.
        columns: ``{metric: (heading, scale, decimals)}``; default :func:`metric_columns`
            (a metric not among them is shown by its key with 4 decimals).

    Returns:
        A table with one row per column key (in the order of first appearance, at most
        :data:`MAX_ROWS`), one column per reproducible metric, then one line per scalar.
        Equal inputs give equal text.
    """
    from dynocc.report.tables import model_label

    rows = rows or {}
    columns = metric_columns() if columns is None else columns
    metrics = [
        m for m, values in headline.items() if isinstance(values, dict) and m not in UNREPRODUCIBLE
    ]
    keys: list[str] = []
    for metric in metrics:
        keys += [k for k in headline[metric] if k not in keys]
    if len(keys) > MAX_ROWS:
        raise ValueError(
            f"evaluate.headline names {len(keys)} rows; the README's table holds at most {MAX_ROWS}"
        )
    names: dict[str, str] = {}
    for metric in metrics:
        for key, name in (rows.get(metric) or {}).items():
            names.setdefault(key, name)
    headings = [columns.get(m, (m, 1.0, 4))[0] for m in metrics]
    lines = [
        "| model | " + " | ".join(headings) + " |",
        "|---" * (len(metrics) + 1) + "|",
    ]
    for key in keys:
        label = model_label(names[key]) if key in names else key
        cells = []
        for metric in metrics:
            _, scale, digits = columns.get(metric, (metric, 1.0, 4))
            value = headline[metric].get(key)
            cells.append("" if value is None else _format(value, scale, digits))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    scalars = [
        f"{SCALARS.get(k, k)}: {v:.3f}."
        for k, v in headline.items()
        if not isinstance(v, dict) and k not in UNREPRODUCIBLE
    ]
    body = "\n".join(lines)
    if scalars:
        body += "\n\n" + " ".join(scalars)
    higher = [columns.get(m, (m, 1.0, 4))[0] for m in metrics if m in higher_is_better_metrics()]
    better = "lower is better" + (f"; higher for {', '.join(higher)}" if higher else "")
    body += (
        f"\n\nMeans over the test windows of the demo ({better}). Every row with its"
        f" standard error, the other models and the segmentation tables: [{report}]({report})."
    )
    return body


def readme_with_headline(readme: str, block: str) -> str:
    """``readme`` with the text between :data:`README_BEGIN` and :data:`README_END` replaced
    by ``block``; the rest of the README is kept byte for byte."""
    if README_BEGIN not in readme or README_END not in readme:
        raise ValueError(f"the README has no {README_BEGIN!r} ... {README_END!r} block")
    head, rest = readme.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    return f"{head}{README_BEGIN}\n{block}\n{README_END}{tail}"


def headline_rows(params: Path) -> dict[str, dict[str, str]]:
    """``evaluate.headline`` of the composed configuration ``params`` (``params.yaml``);
    empty when the file or the key is missing."""
    import yaml

    if not params.exists():
        return {}
    config = yaml.safe_load(params.read_text()) or {}
    return dict((config.get("evaluate") or {}).get("headline") or {})


def main(argv: list[str] | None = None) -> int:
    """``python -m dynocc.report.readme``: write the README's headline table from
    ``metrics/headline.json``."""
    import argparse
    import json

    parser = argparse.ArgumentParser(description=main.__doc__.split("\n")[0])
    parser.add_argument("--readme", default="README.md")
    parser.add_argument("--headline", default="metrics/headline.json")
    parser.add_argument("--params", default="params.yaml", help="names each headline row")
    parser.add_argument("--report", default="reports/results.md", help="the full table's link")
    args = parser.parse_args(argv)
    readme, headline = Path(args.readme), Path(args.headline)
    if not headline.exists():
        print(f"{headline} does not exist: run `dvc repro` first")
        return 1
    block = headline_block(
        json.loads(headline.read_text()), headline_rows(Path(args.params)), args.report
    )
    old = readme.read_text()
    new = readme_with_headline(old, block)
    if new == old:
        print(f"{readme}: the headline table is unchanged")
    else:
        io.write_text(readme, new)
        print(f"updated {readme} from {headline}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
