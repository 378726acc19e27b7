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

import runners


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="geoloc",
        description="Geo-tracking a ground vehicle on aerial imagery: registration of camera and lidar data "
        "against orthophotos, fused with IMU by an EKF or a GTSAM factor graph.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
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
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args.func(args) or 0)
    except (OSError, ValueError) as e:  # bad input, unreadable or unwritable files: a message, no traceback
        logging.getLogger("geoloc").error("%s", e)
        return 1


if __name__ == "__main__":
    sys.exit(main())
