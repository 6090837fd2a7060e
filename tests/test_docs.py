"""The front door and the manual: the README stays short, the MkDocs site builds with
``--strict`` (a broken link, anchor or API reference fails) and no product text names an
issue number."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# What `grep -rEn '\b[Ii]ssues? #?[0-9]+\b' README.md docs conf src` looks for.
ISSUE_NUMBER = re.compile(rb"\b[Ii]ssues? #?[0-9]+\b")
# Build outputs that git ignores and an install rewrites (bytecode, the egg-info's copy of
# the README); they follow the sources.
GENERATED = {"__pycache__", "dynocc.egg-info"}


def test_readme_is_a_front_door_of_at_most_250_lines():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert 0 < len(lines) <= 250, f"README.md has {len(lines)} lines"


def test_readme_headline_table_is_the_one_the_metrics_give():
    """The README's generated block is what `make results` writes from the committed
    metrics/headline.json, so rerunning it leaves the README byte-identical."""
    import json

    from dynocc.report.readme import headline_block, headline_rows, readme_with_headline

    readme = (ROOT / "README.md").read_text()
    headline = json.loads((ROOT / "metrics" / "headline.json").read_text())
    block = headline_block(headline, headline_rows(ROOT / "params.yaml"))
    assert readme_with_headline(readme, block) == readme


def test_no_product_text_names_an_issue_number():
    hits = []
    for top in ["README.md", "docs", "conf", "src"]:
        path = ROOT / top
        files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
        for file in files:
            if GENERATED & set(file.relative_to(ROOT).parts):
                continue
            for number, line in enumerate(file.read_bytes().splitlines(), 1):
                if ISSUE_NUMBER.search(line):
                    hits.append(
                        f"{file.relative_to(ROOT)}:{number}: {line.decode(errors='replace')}"
                    )
    assert not hits, "\n".join(hits)


@pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None,
    reason="mkdocs is not installed (the `docs` extra: pip install -e '.[docs]')",
)
def test_the_manual_builds_with_strict(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    site = tmp_path / "site"
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert (site / "index.html").exists() and (site / "api" / "index.html").exists()
    # mkdocstrings rendered the docstrings (not an empty page).
    api = (site / "api" / "index.html").read_text()
    assert "StreamingForecaster" in api and "PredictorFamily" in api
