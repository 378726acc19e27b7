"""Progress of long work: a live bar on a terminal; in a log file or a pipe, a plain log line every 30 s (and at
the end) instead of carriage-return frames."""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterable

from tqdm import tqdm

__all__ = ["progress_bar"]

log = logging.getLogger("geoloc.progress")
_LOG_INTERVAL_S = 30.0


class _LogLines:
    """A file for tqdm that turns each refresh into one log line."""

    def write(self, text: str) -> None:
        line = text.strip("\r\n ")
        if line:
            log.info("%s", line)

    def flush(self) -> None:
        pass


def progress_bar(iterable: Iterable | None = None, *, enabled: bool = True, **kwargs) -> tqdm:
    """A tqdm bar (``kwargs`` as tqdm's) when ``enabled``: live on a terminal, else a log line every 30 s."""
    if not enabled:
        return tqdm(iterable, disable=True, **kwargs)
    if sys.stderr.isatty():
        return tqdm(iterable, **kwargs)
    kwargs.pop("leave", None)
    return tqdm(iterable, file=_LogLines(), mininterval=_LOG_INTERVAL_S, maxinterval=_LOG_INTERVAL_S, ncols=80,
                ascii=True, leave=True, **kwargs)  # fmt: skip
