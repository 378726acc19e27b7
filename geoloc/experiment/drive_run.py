"""One drive through a run's estimators, the way ``geoloc track|smooth|compare`` and the demo do it: registered in
the closed loop, on the drive's own measurements, or on the registrations of an earlier loop; then written.

    drive = open_drive("DRIVE")
    result = run_on_drive(drive, cfg, mode="auto")        # mode: auto | loop | drive | cached
    write_drive_run(out_dir, result, "comparison.json")

Modes:

- ``loop``: the drive's frames are registered against its aerial tiles in each causal estimator's closed loop
  (geoloc.experiment.closed_loop);
- ``drive``: the drive's own measurements (measurements.csv, GPS);
- ``cached``: the measurements (and lidar odometry) an earlier loop wrote (``registrations/measurements_<loop>.csv``,
  ``odometry_<loop>.csv``), so the networks are not run again;
- ``auto``: ``loop`` when the drive has frames and tiles, else ``drive`` (with a warning when frames have no tiles).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from geoloc.experiment.closed_loop import ClosedLoopResult, run_closed_loop, write_motions, write_registrations
from geoloc.experiment.configs import RunConfigs
from geoloc.experiment.inputs import RunInputs
from geoloc.experiment.report import write_outputs
from geoloc.experiment.runs import EstimatorRun, run_configs
from geoloc.types import Drive

__all__ = ["DriveRun", "NO_TILES", "MODES", "default_tiles_dir", "run_on_drive", "write_drive_run"]

log = logging.getLogger(__name__)

MODES = ("auto", "loop", "drive", "cached")

NO_TILES = (
    "give a tile folder with --tiles DIR, made by `geoloc tiles fetch --drive DRIVE --url ... --out DIR` "
    "(a tile or WMS server) or `geoloc tiles import ORTHOPHOTO.tif --out DIR` (GeoTIFFs, world files)"
)


@dataclass(frozen=True, eq=False)
class DriveRun:
    """What :func:`run_on_drive` produced.

    Attributes:
        drive: the drive as run (with the cached measurements in ``cached`` mode).
        mode: the mode that ran (``loop``, ``drive`` or ``cached``).
        inputs: the prepared inputs every estimator shared.
        runs: the comparison rows.
        context: JSON-ready facts of the run (drive, mode, model, the cached files).
        closed_loop: the loops' registrations and odometry (``loop`` mode), else None.
    """

    drive: Drive
    mode: str
    inputs: RunInputs
    runs: tuple[EstimatorRun, ...]
    context: dict = field(default_factory=dict)
    closed_loop: ClosedLoopResult | None = None


def default_tiles_dir(drive: Drive, tiles: str | Path | None = None) -> Path | None:
    """The aerial tile folder of a run: ``tiles`` (an error when it is not a folder), else ``DRIVE/aerial`` when
    it exists, else None."""
    if tiles is not None:
        if not Path(tiles).is_dir():
            raise FileNotFoundError(f"--tiles {tiles}: not a folder")
        return Path(tiles)
    if drive.root is None:
        return None
    default = Path(drive.root) / "aerial"
    return default if default.is_dir() else None


def run_on_drive(
    drive: Drive,
    cfg: RunConfigs,
    mode: Literal["auto", "loop", "drive", "cached"] = "auto",
    *,
    tiles: str | Path | None = None,
    model: str | None = None,
    method: str = "learned",
    second_pass: bool = True,
    registrations: str | Path | None = None,
    odometry: str | Path | None = None,
    progress: bool = False,
) -> DriveRun:
    """Runs the estimators of ``cfg`` on ``drive`` (see the module docstring).

    Args:
        drive: the drive (geoloc.io.drive.open_drive).
        cfg: the run's configs (geoloc.experiment.configs.load_run_configs).
        mode: ``auto``, ``loop`` or ``drive``; ``registrations`` given means ``cached``.
        tiles: the aerial tile folder (default ``DRIVE/aerial``).
        model: the registration model file, ``untrained``, or None for the shipped one (``loop`` mode).
        method: ``learned`` or ``ncc`` (``loop`` mode).
        second_pass: smoothers re-register around their trajectory and smooth again (``loop`` mode).
        registrations: an earlier loop's ``measurements_<loop>.csv`` (``cached`` mode).
        odometry: with ``registrations``: that loop's ``odometry_<loop>.csv``.
        progress: progress bars.

    Raises:
        ValueError: ``odometry`` without ``registrations``, an unknown mode.
        FileNotFoundError: ``loop`` mode without tiles.
    """
    if mode not in MODES:
        raise ValueError(f"registration mode {mode!r}: expected one of {MODES}")
    tiles_dir = default_tiles_dir(drive, tiles)
    if registrations is not None:
        from geoloc.io.generic_csv import read_measurements_csv

        drive = replace(drive, measurements=tuple(read_measurements_csv(registrations)))
        mode = "cached"
    elif odometry is not None:
        raise ValueError("--odometry: only with --registrations (a loop gives its own odometry)")
    elif mode == "auto":
        mode = "loop" if drive.frames and tiles_dir is not None else "drive"
        if drive.frames and tiles_dir is None:
            log.warning("%s: the drive has camera/lidar frames but no aerial tiles, so it is not registered (the "
                        "drive's own measurements are used); %s", drive.root or drive.name, NO_TILES)  # fmt: skip
    context: dict = {"drive": drive.name, "profile": cfg.profile, "registration": mode}
    if mode == "loop":
        from geoloc.aerial import TileSource
        from geoloc.aerial.coverage import require_tiles_cover
        from geoloc.model.registration import load_model

        if tiles_dir is None:
            raise FileNotFoundError(f"{drive.root or drive.name}: --registration loop needs aerial tiles; {NO_TILES}")
        source = TileSource(tiles_dir)
        require_tiles_cover(source, drive)  # imagery of another place: stop before any work
        net, info = (None, {}) if method == "ncc" else load_model(model)
        res = run_closed_loop(drive, net, source, cfg, second_pass=second_pass, method=method, progress=progress)
        context.update({"model": model or "shipped", "method": method, "model_info": info})
        return DriveRun(drive, mode, res.inputs, res.runs, context, res)
    motions = ()
    if mode == "cached":
        context["registrations"] = str(registrations)
        if odometry is not None:
            from geoloc.io.odometry_csv import read_motions_csv

            motions = read_motions_csv(odometry)
            context["odometry"] = str(odometry)
    inputs, runs = run_configs(drive, cfg, progress, motions)
    return DriveRun(drive, mode, inputs, tuple(runs), context)


def write_drive_run(out_dir: str | Path, result: DriveRun, json_name: str, context: dict | None = None) -> dict:
    """Writes a run's outputs to ``out_dir`` (geoloc.experiment.report.write_outputs) and, after a closed loop,
    ``registrations/`` (each loop's registrations and odometry, and a second pass's). ``context`` adds to the
    run's own in the JSON. Returns the JSON dict."""
    out = Path(out_dir)
    loop = result.closed_loop
    if loop is not None:
        for name, res in loop.loops.items():
            write_registrations(out / "registrations", name, res.records)
            write_motions(out / "registrations", name, res.motions)
        for label, records in loop.second_pass.items():
            write_registrations(out / "registrations", label, records)
    return write_outputs(out, result.runs, result.inputs, json_name, {**result.context, **(context or {})},
                         result.drive.anchor)  # fmt: skip
