"""Progress bars for long work, shown only on a terminal: a log file or a pipe gets no carriage-return frames."""

from __future__ import annotations

from collections.abc import Iterable

from tqdm import tqdm

__all__ = ["progress_bar"]


def progress_bar(iterable: Iterable | None = None, *, enabled: bool = True, **kwargs) -> tqdm:
    """A tqdm bar when ``enabled`` and stderr is a terminal, else a silent pass-through (``kwargs`` as tqdm's)."""
    return tqdm(iterable, disable=None if enabled else True, **kwargs)
