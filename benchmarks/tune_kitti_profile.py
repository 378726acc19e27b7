"""How configs/profiles/gtsam_kitti.yaml was chosen, split from where it is evaluated.

The KITTI logs of the gtsam wheel are cut in two halves at the middle of the IMU log. The tuning half (the first)
is the only data the sweep sees: every 10th GPS fix used, the held-out epochs scored, the shipped profile with the
swept key overridden. The evaluation half (the second, a drive of its own, started from its first ground-truth
epoch) is run once, with the shipped profile as it is, and never enters the choice.

Swept: the graph's gyroscope noise density (the profile's one figure not taken from the IMU's datasheet, the GPS's
stated accuracy or the logs' own ranges; docs/estimators.md, "Profiles"), for iSAM2 and batch separately (each
has its own section in the profile). Prints the sweep, the value each picks (lowest held-out RMSE on the tuning
half: smoothed iSAM2's for ``isam2``, batch's for ``batch``) against the profile's, and the evaluation half's
table; writes benchmarks/results/tune_kitti_profile.json. Exits 1 when a pick is not the profile's value, i.e.
when the profile is not what tuning on the first half alone chooses.

    python benchmarks/tune_kitti_profile.py [--every-n 10] [--values 1.75e-4,5e-4,1e-3,2e-3,4e-3,8e-3]
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.experiment import load_profile, load_run_configs, run_configs  # noqa: E402
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.io.gtsam_kitti import gtsam_kitti_drive  # noqa: E402
from geoloc.types import Drive  # noqa: E402

PROFILE = "gtsam_kitti"
KEY = "graph.imu.gyro_noise_density_radps_rthz"
ROWS = {"isam2": "isam2_smoothed", "batch": "batch"}  # profile section -> the row its pick is scored on


def half(drive: Drive, first: bool) -> Drive:
    """The first or second half of ``drive``, cut at the middle of its IMU log (each a drive of its own)."""
    t0, t1 = float(drive.imu.t_s[0]), float(drive.imu.t_s[-1])
    mid = 0.5 * (t0 + t1)
    lo, hi = (t0, mid) if first else (mid, t1 + 1.0)
    return drive.slice_time(lo, hi, f"{drive.name}_{'first' if first else 'second'}_half")


def held_out_rmse(drive: Drive, overrides: list[str]) -> dict[str, float]:
    cfg = load_run_configs(("ekf", "isam2", "batch"), overrides, PROFILE)
    _, runs = run_configs(drive, cfg, progress=False)
    return {r.label: float(r.metrics_held_out.ape_rmse_m) for r in runs if r.metrics_held_out is not None}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every-n", type=int, default=10)
    parser.add_argument("--values", default="1.75e-4,5e-4,1e-3,2e-3,4e-3,8e-3")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "tune_kitti_profile.json"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    values = [float(v) for v in args.values.split(",")]
    shipped_cfg = load_run_configs(tuple(ROWS), [], load_profile(PROFILE)).estimators  # graph: and own sections
    shipped = {sec: float(shipped_cfg[sec].graph.imu.gyro_noise_density_radps_rthz) for sec in ROWS}

    t_start = time.perf_counter()
    drive = gtsam_kitti_drive(every_n=args.every_n)
    tune, evaluate = half(drive, True), half(drive, False)
    sweep = {}
    for v in values:
        sweep[v] = held_out_rmse(tune, [f"isam2.{KEY}={v}", f"batch.{KEY}={v}"])
        print(f"tuning half, {KEY}={v:g}: " + "  ".join(f"{r} {sweep[v][r]:.3f}" for r in ROWS.values()), flush=True)
    pick = {sec: min(values, key=lambda v, r=row: sweep[v][r]) for sec, row in ROWS.items()}
    evaluation = held_out_rmse(evaluate, [])

    span = lambda d: f"{d.imu.t_s[0]:.1f}-{d.imu.t_s[-1]:.1f} s, {len(d.measurements)} fixes"  # noqa: E731
    print(f"\nheld-out RMSE [m], every {args.every_n}th fix; tuning half {span(tune)}")
    print(f"{KEY:<44}" + "".join(f"{r:>24}" for r in ROWS.values()))
    for v in values:
        cells = []
        for sec, row in ROWS.items():
            mark = ("*" if v == pick[sec] else "") + (" (profile)" if np.isclose(v, shipped[sec]) else "")
            cells.append(f"{f'{sweep[v][row]:.3f}{mark}':>24}")
        print(f"{v:<44g}" + "".join(cells))
    print("(* the tuning half's pick per estimator)")
    print(f"\nevaluation half ({span(evaluate)}), the shipped profile, never tuned on:")
    for k, r in evaluation.items():
        print(f"  {k:<16}{r:>8.3f}")
    ok = all(bool(np.isclose(pick[sec], shipped[sec])) for sec in ROWS)
    for sec in ROWS:
        verdict = "PASS" if np.isclose(pick[sec], shipped[sec]) else "FAIL"
        print(f"\n{sec}: the tuning half picks {pick[sec]:g}; the profile has {shipped[sec]:g}: {verdict}", end="")
    print()
    write_json_atomic(
        args.out,
        {
            "benchmark": "tune_kitti_profile",
            "every_n": args.every_n,
            "key": KEY,
            "tuning_half": {"span": span(tune), "sweep": {f"{v:g}": sweep[v] for v in values}, "pick": pick},
            "profile_value": shipped,
            "evaluation_half": {"span": span(evaluate), "held_out_rmse_m": evaluation},
            "profile_is_the_pick": ok,
            "wall_s": time.perf_counter() - t_start,
        },
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
