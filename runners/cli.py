"""The ``geoloc`` console script.

Each runner module in this package that defines ``register(subparsers)`` adds one subcommand; the module's
``register`` creates its parser and sets ``func`` (called with the parsed args, returns an exit code). So a
subcommand appears when the work behind it lands, and ``geoloc --help`` lists what exists.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
import warnings

import runners


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="geoloc",
        description="Geo-tracking a ground vehicle on aerial imagery: registration of camera and lidar data "
        "against orthophotos, fused with IMU by an EKF or a GTSAM factor graph.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--debug", action="store_true", help="on an error, the traceback too (implies --verbose)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(runners.__path__), key=lambda m: m.name):
        if info.name == "cli" or info.name.startswith("_"):
            continue
        module = importlib.import_module(f"runners.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose or args.debug else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    log = logging.getLogger("geoloc")
    # warnings (a reader's missing-frame policy, a library's) go through the log like every other message: one
    # line, no source line
    warnings.showwarning = lambda message, category, filename, lineno, file=None, line=None: log.warning("%s", message)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        log.error("interrupted")
        return 130
    except Exception as e:  # every failure: one line, exit 1; the traceback behind --debug
        if args.debug:
            log.exception("%s", e)
        elif isinstance(e, (OSError, ValueError)):  # bad input, unreadable or unwritable files, estimator failures
            log.error("%s", _one_line(e))
        else:
            log.error("%s (geoloc --debug ... shows the traceback)", _one_line(e))
        return 1


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text if isinstance(e, (OSError, ValueError)) else f"{type(e).__name__}: {text}"


if __name__ == "__main__":
    sys.exit(main())
