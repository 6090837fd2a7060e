"""The interface every data source implements, and the check its options use."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

from dynocc.data.frame import Segment
from dynocc.errors import ConfigError


class DataSource:
    """A reader of one dataset layout, registered as ``("source", name)``.

    A subclass in a module of :mod:`dynocc.data.sources` (or of any module imported before
    the configuration is validated) becomes ``data.source=<name>``::

        @register("source", "my_lidar")
        class MyLidar(DataSource):
            options = MyLidarOptions

            def open_segments(self, root, options):
                ...

    Attributes:
        options: the dataclass of the source's section ``data.<name>`` (None: the source
            has no options). Its fields declare types only; the defaults live in
            ``conf/data/<name>.yaml``. A ``validate()`` method, if present, raises
            :class:`dynocc.errors.ConfigError` naming the ``data.<name>.<field>`` at fault.
    """

    options: ClassVar[type | None] = None

    def open_segments(self, root: Path, options: Any) -> list[Segment]:
        """The segments under ``root`` in a stable order; frames stream lazily.

        Args:
            root: the configured ``data.root``.
            options: an instance of :attr:`options` holding ``data.<name>``, or None.

        A segment that cannot be opened comes back as
        :func:`dynocc.data.frame.unreadable_segment` (its frames raise the error), so a
        stage reports it and goes on; a ``root`` that does not hold the layout at all
        raises :class:`dynocc.errors.SourceError`.
        """
        raise NotImplementedError

    def fingerprint(self, root: Path, options: Any) -> str | None:
        """The fingerprint the producer of the data under ``root`` recorded, or None (files
        that are what they are). A new fingerprint makes ``preprocess`` redo its grids."""
        return None


def require(condition: bool, key: str, value: Any, expectation: str) -> None:
    """Raise ConfigError ``"<key> must be <expectation>, got <value>"`` unless ``condition``."""
    if not condition:
        raise ConfigError(f"{key} must be {expectation}, got {value!r}")
