"""argparse ``type=`` converters shared by the runners: finite and positive numbers, with messages that say why."""

from __future__ import annotations

import argparse
import math

__all__ = ["finite_float", "positive_float", "positive_int"]


def finite_float(text: str) -> float:
    """A finite float (no NaN or infinity)."""
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text}: must be finite")
    return value


def positive_float(text: str) -> float:
    """A finite float > 0."""
    value = finite_float(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text}: must be > 0")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text}: must be an integer >= 1")
    return value
