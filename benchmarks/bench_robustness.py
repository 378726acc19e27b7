"""Robustness matrix of the estimators with their default configuration: faults x IMU noise, on drives made here.

Drives: ``random_drive_motion`` (seeds ``--seeds``, 300 s each), IMU at 100 Hz, (x, y, yaw) measurements at 10 Hz
with honest sigmas 0.5 m and 0.5 deg. Rows (each derived from the same clean measurements, geoloc.sim.faults):

- ``clean``;
- ``outliers``: 20 % gross outliers, 5-50 m and 5-30 deg off, nominal covariance;
- ``bursts``: 2 s bursts of consecutive measurements all off by the same 5-30 m and 0-10 deg, 10 % of the time;
- ``outage``: 30 s without measurements (starting at a random time in the middle of the drive).

Columns: the IMU as the estimators' configs assume it (the simulator's KITTI-grade defaults); with both bias
random walks 10 times that; with the white-noise densities and the bias random walks all 5 times that. Every
estimator runs with the shipped configs (configs/estimators/), as ``geoloc compare`` runs them; ``KEY=VALUE``
overrides (as compare's) are for experiments and are recorded.

Goals, in every cell (mean APE over the seeds): robust batch within 1.5x its clean APE (same column); no estimator
diverges: its APE stays under 5 m wherever it has measurements, and inside an outage (where the error of dead
reckoning grows with the IMU, not with the estimator) its error stays inside its own 99.99 % position ellipse at
99 % of the epochs (it knows how lost it is, so the first measurement after the outage passes its gate); online
iSAM2 at most the EKF (at most 1.1x it with the 5x IMU, where it ties: that ordering is within the seed spread);
smoothed iSAM2 and batch below the EKF; batch below online iSAM2. Each ordering is printed with its per-seed
ratios, marked where the seeds disagree. After every burst and the
outage, each estimator is back to its error on the clean drive (at most 1.5x it + 0.1 m at every epoch from then
on, up to the next fault; for the smoothers, which see measurements after the epoch they estimate, up to 5 s
before it: a smoother's error rises ahead of the next burst, which is not a failure to recover) within 10 s of
good measurements. Exits 1 when a goal is missed.

    python benchmarks/bench_robustness.py [--seeds 11,12,13] [--duration-s 300] [--out ...] [KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.estimation.gating import chi2_quantile  # noqa: E402
from geoloc.estimation.interface import Trajectory  # noqa: E402
from geoloc.experiment import load_run_configs, run_configs  # noqa: E402
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.sim.faults import FaultInterval, with_bursts, with_outage, with_outliers  # noqa: E402
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu  # noqa: E402
from geoloc.sim.measurements import simulate_pose_measurements  # noqa: E402
from geoloc.sim.motion import random_drive_motion  # noqa: E402
from geoloc.types import Drive, PoseSeries  # noqa: E402

ESTIMATORS = ("ekf", "isam2", "batch")
LABELS = ("ekf", "isam2_online", "isam2_smoothed", "batch")
ROW_NAMES = ("clean", "outliers", "bursts", "outage")
#: column -> (factor on the IMU's white-noise densities, factor on its bias random walks), against the configs'
COLUMNS = {"imu_as_configured": (1.0, 1.0), "bias_rw_10x": (1.0, 10.0), "noise_and_bias_rw_5x": (5.0, 5.0)}
RATE_HZ = 10.0
SIGMA_XY_M = 0.5
SIGMA_YAW_DEG = 0.5
MAX_APE_M = 5.0
RECOVERY_S = 10.0
#: rows that estimate an epoch from later measurements too, and how far ahead they see (iSAM2's default lag; batch
#: sees the whole drive, but a fault's pull on its estimates fades within seconds, as it does for the lag)
LOOKAHEAD_S = {"isam2_smoothed": 5.0, "batch": 5.0}
#: (a, b): estimator a below estimator b, the headline orderings
ORDERINGS = (("isam2_online", "ekf"), ("isam2_smoothed", "ekf"), ("batch", "ekf"), ("batch", "isam2_online"))
#: where the IMU is noisier than the graph assumes (5x against 3x), online iSAM2 ties the EKF: per seed 0.88 to
#: 1.06 of it on clean, outlier and burst drives (seeds 11-13), so "at most the EKF" is within the seed spread
ONLINE_TIE = {"noise_and_bias_rw_5x": 1.1}
OUTAGE_PROBABILITY = 0.9999  # the ellipse an outage's error must stay in ...
MAX_OUTSIDE = 0.01  # ... at all but this share of the outage's epochs (worst seed)


def make_drives(seed: int, duration_s: float, factors: tuple[float, float]) -> dict:
    """The four drives of one seed and IMU column (``factors``: see :data:`COLUMNS`): row -> (Drive, faults)."""
    motion = random_drive_motion(seed=seed, duration_s=duration_s)
    noise = ImuNoiseConfig().scaled(*factors)
    imu = simulate_imu(motion, None, noise, np.random.default_rng(seed + 1))
    clean = simulate_pose_measurements(
        motion, RATE_HZ, SIGMA_XY_M, math.radians(SIGMA_YAW_DEG), np.random.default_rng(seed + 2)
    )
    t_gt = np.concatenate([[motion.t_s[0]], [m.t_s for m in clean]])
    gt_poses = motion.at(t_gt).poses()
    gt = PoseSeries(gt_poses.t_s, gt_poses.T_world_body)
    outliers = with_outliers(clean, np.random.default_rng(seed + 3))
    bursts, burst_intervals = with_bursts(clean, np.random.default_rng(seed + 4))
    t_out = float(np.random.default_rng(seed + 5).uniform(0.3, 0.6) * duration_s)
    outage, outage_interval = with_outage(clean, t_out, 30.0)
    rows = {"clean": (clean, ()), "outliers": (outliers, ()), "bursts": (bursts, burst_intervals)}
    rows["outage"] = (outage, (outage_interval,))
    return {
        name: (Drive(name=f"seed{seed}_{name}", imu=imu, ground_truth=gt, measurements=meas), faults)
        for name, (meas, faults) in rows.items()
    }


def recovery_s(
    t_s: np.ndarray, err_m: np.ndarray, clean_err_m: np.ndarray, t_end_s: float, t_next_s: float = np.inf
) -> float:
    """Seconds after ``t_end_s`` from which the error stays within 1.5x + 0.1 m of the same estimator's error at
    the same epoch of the clean drive (looked at over 20 s, or up to the next fault at ``t_next_s``)."""
    win = (t_s > t_end_s) & (t_s <= t_end_s + 2 * RECOVERY_S) & (t_s < t_next_s)
    bad = np.flatnonzero(win & (err_m > 1.5 * clean_err_m + 0.1))
    return 0.0 if len(bad) == 0 else float(t_s[bad[-1]] - t_end_s)


def outage_consistency(traj: Trajectory, gt: PoseSeries, outages: list[FaultInterval]) -> float | None:
    """Share of the trajectory's epochs inside ``outages`` whose position error lies outside the estimator's own
    99.99 % ellipse (squared Mahalanobis distance of the xy error under its xy covariance, 2 dof); None without
    outages."""
    sel = np.zeros(len(traj.t_s), bool)
    for f in outages:
        sel |= (traj.t_s >= f.t_start_s) & (traj.t_s <= f.t_end_s)
    if not sel.any():
        return None
    gt_xy = np.stack([np.interp(traj.t_s[sel], gt.t_s, gt.T_world_body[:, i, 3]) for i in (0, 1)], axis=1)
    err = traj.T_world_body[sel, :2, 3] - gt_xy  # (N, 2) world frame
    d2 = np.einsum("ni,nij,nj->n", err, np.linalg.inv(traj.cov_xy_yaw[sel, :2, :2]), err)
    return float(np.mean(d2 > chi2_quantile(OUTAGE_PROBABILITY, 2)))


def run_cell(drive: Drive, faults: tuple[FaultInterval, ...], overrides: list[str]) -> dict:
    cfg = load_run_configs(ESTIMATORS, overrides)
    _, runs = run_configs(drive, cfg, progress=False)
    outages = [f for f in faults if f.kind == "outage"]
    out = {}
    for r in runs:
        m = r.metrics
        measured = np.ones(len(m.t_s), bool)
        for f in outages:
            measured &= (m.t_s < f.t_start_s) | (m.t_s > f.t_end_s)
        out[r.label] = {
            "ape_mean_m": m.ape_mean_m,
            "ape_max_m": m.ape_max_m,
            "ape_max_measured_m": float(m.ape_m[measured].max()),
            "outage_outside_ellipse": outage_consistency(r.trajectory, drive.ground_truth, outages),
            "runtime_s": r.runtime_s,
            "t_s": m.t_s,
            "ape_m": m.ape_m,
            "measurements": {k: r.extra[k] for k in ("rejected", "downweighted", "resets") if k in r.extra},
        }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="11,12,13")
    parser.add_argument("--duration-s", type=float, default=300.0)
    parser.add_argument("--rows", default=",".join(ROW_NAMES))
    parser.add_argument("--columns", default=",".join(COLUMNS))
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_robustness.json"))
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="as geoloc compare's (experiments only)")
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = [r for r in args.rows.split(",") if r]
    columns = [c for c in args.columns.split(",") if c]
    if "clean" not in rows:
        rows.insert(0, "clean")  # the reference of every other row

    t_start = time.perf_counter()
    per_seed: dict = {c: {r: [] for r in rows} for c in columns}
    for col in columns:
        for seed in seeds:
            drives = make_drives(seed, args.duration_s, COLUMNS[col])
            clean = None
            for row in rows:
                drive, faults = drives[row]
                t0 = time.perf_counter()
                cell = run_cell(drive, faults, args.overrides)
                if row == "clean":
                    clean = cell
                for label, res in cell.items():
                    ref = np.interp(res["t_s"], clean[label]["t_s"], clean[label]["ape_m"])
                    ahead = LOOKAHEAD_S.get(label, 0.0)
                    nxt = [g.t_start_s - ahead for g in faults[1:]] + [np.inf] if faults else []
                    rec = [
                        recovery_s(res["t_s"], res["ape_m"], ref, f.t_end_s, n)
                        for f, n in zip(faults, nxt, strict=True)
                    ]
                    res["worst_recovery_s"] = max(rec) if rec else None
                per_seed[col][row].append(cell)
                print(
                    f"{col:<22} seed {seed:<4} {row:<9} "
                    + "  ".join(f"{k} {cell[k]['ape_mean_m']:.3f}" for k in LABELS)
                    + f"  ({time.perf_counter() - t0:.0f} s)",
                    flush=True,
                )

    cells: dict = {}
    for col in columns:
        cells[col] = {}
        for row in rows:
            runs = per_seed[col][row]
            cells[col][row] = {
                label: {
                    "ape_mean_m": float(np.mean([c[label]["ape_mean_m"] for c in runs])),
                    "ape_max_m": float(np.max([c[label]["ape_max_m"] for c in runs])),
                    "ape_max_measured_m": float(np.max([c[label]["ape_max_measured_m"] for c in runs])),
                    "outage_outside_ellipse": None
                    if runs[0][label]["outage_outside_ellipse"] is None
                    else float(np.max([c[label]["outage_outside_ellipse"] for c in runs])),
                    "worst_recovery_s": None
                    if runs[0][label]["worst_recovery_s"] is None
                    else float(np.max([c[label]["worst_recovery_s"] for c in runs])),
                    "per_seed_ape_mean_m": [c[label]["ape_mean_m"] for c in runs],
                    "measurements": [c[label]["measurements"] for c in runs],
                }
                for label in LABELS
            }

    checks: dict[str, bool] = {}
    orderings: dict[str, dict] = {}
    for col in columns:
        clean_batch = cells[col]["clean"]["batch"]["ape_mean_m"]
        for row in rows:
            c = cells[col][row]
            ape = {k: c[k]["ape_mean_m"] for k in LABELS}
            p = f"{col}/{row}: "
            checks[p + "batch <= 1.5x its clean"] = ape["batch"] <= 1.5 * clean_batch
            checks[p + f"max APE < {MAX_APE_M:g} m with measurements"] = all(
                c[k]["ape_max_measured_m"] < MAX_APE_M for k in LABELS
            )
            if row == "outage":
                checks[p + f"outage error inside own ellipse at {1 - MAX_OUTSIDE:.0%}"] = all(
                    c[k]["outage_outside_ellipse"] <= MAX_OUTSIDE for k in LABELS
                )
            for a, b in ORDERINGS:  # on the mean over the seeds; the per-seed ratios say how close it is
                if a == "isam2_online":
                    k = ONLINE_TIE.get(col, 1.0)
                    name = p + f"{a} <= {f'{k:g} x ' if k != 1.0 else ''}{b}"
                    checks[name] = ape[a] <= k * ape[b]
                else:
                    name = p + f"{a} < {b}"
                    checks[name] = ape[a] < ape[b]
                per_seed = np.array(c[a]["per_seed_ape_mean_m"]) / np.array(c[b]["per_seed_ape_mean_m"])
                orderings[name] = {
                    "ratio_of_means": ape[a] / ape[b],
                    "per_seed_ratio": per_seed.tolist(),
                    "within_seed_spread": bool(per_seed.min() <= 1.0 <= per_seed.max()),
                }
            if row in ("bursts", "outage"):
                worst = max(c[k]["worst_recovery_s"] for k in LABELS)
                checks[p + f"recovery <= {RECOVERY_S:g} s"] = worst <= RECOVERY_S

    print(f"\nmean APE [m] over seeds {seeds} (max APE in brackets), default configuration:")
    head = f"{'column':<22}{'row':<10}" + "".join(f"{k:>22}" for k in LABELS) + f"{'recovery_s':>12}"
    print(head + "\n" + "-" * len(head))
    for col in columns:
        for row in rows:
            c = cells[col][row]
            line = f"{col:<22}{row:<10}" + "".join(
                f"{c[k]['ape_mean_m']:>13.3f} ({c[k]['ape_max_m']:>5.2f})" for k in LABELS
            )
            rec = [c[k]["worst_recovery_s"] for k in LABELS if c[k]["worst_recovery_s"] is not None]
            print(line + (f"{max(rec):>12.1f}" if rec else f"{'':>12}"))
    print("\norderings (checked on the mean over the seeds): ratio of the means, per-seed ratios; 'within' where the")
    print("seeds disagree, i.e. the ordering is within the spread across seeds and one drive could not call it:")
    for name, o in orderings.items():
        per = ", ".join(f"{r:.3f}" for r in o["per_seed_ratio"])
        print(f"  {name:<52}{o['ratio_of_means']:>7.3f}  [{per}]{'  within' if o['within_seed_spread'] else ''}")
    failed = [k for k, v in checks.items() if not v]
    print(f"\n{len(checks) - len(failed)} of {len(checks)} goals met" + ("" if not failed else "; missed:"))
    for k in failed:
        print(f"  {k}")

    result = {
        "benchmark": "bench_robustness",
        "seeds": seeds,
        "duration_s": args.duration_s,
        "rate_hz": RATE_HZ,
        "sigma_xy_m": SIGMA_XY_M,
        "sigma_yaw_deg": SIGMA_YAW_DEG,
        "overrides": args.overrides,
        "wall_s": time.perf_counter() - t_start,
        "cells": cells,
        "orderings": orderings,
        "checks": checks,
        "passed": not failed,
    }
    write_json_atomic(args.out, result)
    return 0 if not failed else 1


if __name__ == "__main__":
    sys.exit(main())
