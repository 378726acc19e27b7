"""argparse helpers shared by the runners: ``type=`` converters for finite and positive numbers, with messages that
say why, and the default action of a command whose sub-action is missing."""

from __future__ import annotations

import argparse
import math

__all__ = ["IntermixedParser", "finite_float", "help_and_fail", "positive_float", "positive_int"]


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


def help_and_fail(parser: argparse.ArgumentParser) -> int:
    """Prints the parser's help; returns the exit status 2 (a command given without its sub-action)."""
    parser.print_help()
    return 2


class IntermixedParser(argparse.ArgumentParser):
    """Parses options and positionals in any order (``DRIVE --out OUT key=value``): argparse otherwise binds
    the optional positional list to the first positional chunk and rejects overrides given after an option."""

    _busy = False

    def parse_known_args(self, args=None, namespace=None):
        if self._busy:  # parse_known_intermixed_args calls back into parse_known_args
            return super().parse_known_args(args, namespace)
        self._busy = True
        try:
            return self.parse_known_intermixed_args(args, namespace)
        finally:
            self._busy = False
