"""The manual's worked examples as code the tests run, so that the pages stay true.

:func:`code_block` reads a fenced block of a section of a page in ``docs/``;
:func:`scratch_plugin` saves a block as one file of a package that the registry scans for a
kind (as a new file in ``src/dynocc/...`` would be found), in a scratch folder so that a test
writes nothing into the source tree, and forgets it afterwards.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path

from dynocc import registry

DOCS = Path(__file__).resolve().parents[1] / "docs"


def section(page: str, heading: str) -> str:
    """The text of ``docs/<page>`` from the ``## <heading>`` line to the next ``## ``."""
    return (DOCS / page).read_text().split(f"## {heading}", 1)[1].split("\n## ", 1)[0]


def code_block(page: str, heading: str, language: str = "python") -> str:
    """The first ``language`` fenced block of that section."""
    return section(page, heading).split(f"```{language}\n", 1)[1].split("```", 1)[0]


@contextlib.contextmanager
def scratch_plugin(
    tmp_path: Path,
    monkeypatch,
    kind: str,
    module: str,
    code: str,
    registered: list[tuple[str, str]],
) -> Iterator[Path]:
    """``code`` saved as ``<scratch package>/<module>.py``, scanned for ``kind``; on exit the
    ``registered`` ``(kind, name)`` parts are unregistered and the package unloaded."""
    package = tmp_path / "plugins" / f"dynocc_test_{kind}_plugins"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / f"{module}.py").write_text(code)
    monkeypatch.syspath_prepend(str(package.parent))
    scanned = (*registry.BUILTIN_PACKAGES[kind], package.name)
    monkeypatch.setitem(registry.BUILTIN_PACKAGES, kind, scanned)
    try:
        yield package
    finally:
        for part_kind, name in registered:
            registry.unregister(part_kind, name)
        registry._imported.discard(package.name)
        for name in [n for n in sys.modules if n.startswith(package.name)]:
            del sys.modules[name]
