"""The README's *Results* block, copied from ``reports/results.md`` (``make results``).

``python -m dynocc.report.readme --readme README.md --report reports/results.md`` replaces
the text between :data:`README_BEGIN` and :data:`README_END` of the README.
"""

from __future__ import annotations

from pathlib import Path

from dynocc import io

README_BEGIN = "<!-- results:begin (generated from reports/results.md by `make results`) -->"
README_END = "<!-- results:end -->"


def readme_with_results(readme: str, report: str, report_dir: str = "reports") -> str:
    """``readme`` with the text between :data:`README_BEGIN` and :data:`README_END` replaced
    by ``report`` (its title dropped, headings moved one level down, relative image links
    rewritten from ``report_dir`` to the README's folder)."""
    import os
    import re

    if README_BEGIN not in readme or README_END not in readme:
        raise ValueError(f"the README has no {README_BEGIN!r} ... {README_END!r} block")
    lines = report.splitlines()
    if lines and lines[0].startswith("# "):
        lines = lines[1:]
    body = "\n".join(("#" + line) if line.startswith("#") else line for line in lines).strip()

    def relink(match: re.Match) -> str:
        target = match.group(2)
        if "://" in target or target.startswith("/"):
            return match.group(0)
        return f"{match.group(1)}({os.path.normpath(os.path.join(report_dir, target))})"

    body = re.sub(r"(!\[[^\]]*\])\(([^)]+)\)", relink, body)
    head, rest = readme.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    return f"{head}{README_BEGIN}\n{body}\n{README_END}{tail}"


def main(argv: list[str] | None = None) -> int:
    """``python -m dynocc.report.readme --readme README.md --report reports/results.md``:
    copy the report into the README's results block."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__.split("\n")[0])
    parser.add_argument("--readme", default="README.md")
    parser.add_argument("--report", default="reports/results.md")
    args = parser.parse_args(argv)
    readme, report = Path(args.readme), Path(args.report)
    if not report.exists():
        print(f"{report} does not exist: run `dvc repro` first")
        return 1
    io.write_text(
        readme, readme_with_results(readme.read_text(), report.read_text(), str(report.parent))
    )
    print(f"updated {readme} from {report}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
