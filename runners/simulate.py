"""``geoloc simulate``: a synthetic town and drive, written in the KITTI-360 layout with aerial tiles."""

from __future__ import annotations

import logging

from geoloc.sim.drive import load_simulation_config, simulate_drive

log = logging.getLogger("geoloc.simulate")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="simulate a drive through a synthetic town (KITTI-360 layout + aerial tiles)",
        description="Generate a town from a seed and a style, drive a route through it and write the drive in the "
        "KITTI-360 layout (cameras, lidar, OXTS, poses, 100 Hz imu.csv), the aerial tiles of another epoch, "
        "town.json and preview.png (docs/simulator.md). The same seed and config give the same files, byte for "
        "byte; an interrupted run into the same folder resumes.",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (new, empty, or to resume)")
    parser.add_argument("--seed", type=int, default=None, help="seed of town, route and noise (config: seed)")
    parser.add_argument("--style", default=None, help="town style: urban, suburban or rural (config: style)")
    parser.add_argument("--duration-s", type=float, default=None, metavar="T", help="drive duration, seconds")
    parser.add_argument(
        "--config", default="sim/default.yaml", metavar="YAML", help="config file (default: configs/sim/default.yaml)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="config overrides, e.g. render_every=5 sensors.lidar.n_azimuth=2048",
    )
    parser.set_defaults(func=_run)


def _run(args) -> int:
    overrides = list(args.overrides)
    for key, value in (("seed", args.seed), ("style", args.style), ("duration_s", args.duration_s)):
        if value is not None:
            overrides.append(f"{key}={value}")
    cfg = load_simulation_config(args.config, overrides)
    result = simulate_drive(args.out, cfg, progress=not args.no_progress)
    log.info(
        "%s: %d frames (%d rendered, %d already there), %.0f m driven, town seed %d (%s)",
        result.root,
        result.n_frames,
        len(result.rendered_frames),
        len(result.skipped_frames),
        result.driven_length_m,
        cfg.seed,
        cfg.style,
    )
    return 0
