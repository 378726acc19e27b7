"""Calibration of registrations (paper III-F): are the covariances R honest on towns never seen?

Frames are registered with the search centred on a prior drawn from N(truth, Sigma_prior) (what an estimator's
prediction is, when its covariance is right), at two prior sizes: ``tracking`` (1 m, 1 deg) and ``wide``
(4 m, 3 deg: after an outage). Each score volume is calibrated with the prior (geoloc.calibration); the errors of
z are checked against R: the share inside the 1, 2 and 3 sigma ellipses (ideal 39 / 86 / 99 %) and the NEES
(ideal mean 3, median 2.37), over the accepted registrations and over all of them.

``--fit`` first fits the calibration on the *validation* towns of configs/train/default.yaml (never the
evaluation towns): the sharpness gamma of L ~ (S + 1)^gamma that maximises the mean log-density of the truth
under N(z, R), then the scale of R that puts 86.5 % of the accepted errors inside their 2-sigma ellipses; it
prints them (configs/calibration.yaml holds the defaults). Without ``--fit`` the defaults are evaluated, with
the paper's gamma = 1 beside them.

Evaluation towns: seeds 3001-3006 (those of bench_registration). Goal: on the held-out towns, with the defaults,
the accepted registrations' 2-sigma coverage within [80, 92] % and their median NEES within [1.5, 3.5]. Exits 1
when missed.

    python benchmarks/bench_calibration.py [--fit] [--model PATH] [--work runs/bench_registration]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.calibration import CalibrationConfig, calibrate_volume, calibration_quality  # noqa: E402
from geoloc.config import load_config  # noqa: E402
from geoloc.geometry import wrap_angle_rad  # noqa: E402
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.model.registration import load_model  # noqa: E402
from geoloc.train.cache import build_cache  # noqa: E402
from geoloc.train.data import TownSpec, TrainDataConfig, generate_towns  # noqa: E402
from geoloc.train.evaluate import VolumeSet, collect_volumes  # noqa: E402
from geoloc.train.pipeline import load_train_config  # noqa: E402

TOWNS = [TownSpec(3001, "urban"), TownSpec(3002, "suburban"), TownSpec(3003, "rural"),
         TownSpec(3004, "urban"), TownSpec(3005, "suburban"), TownSpec(3006, "rural")]  # fmt: skip
PRIORS = {
    "tracking": np.diag([1.0, 1.0, math.radians(1.0)]) ** 2,
    "wide": np.diag([4.0, 4.0, math.radians(3.0)]) ** 2,
}
SHARPNESS_GRID = (1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0, 150.0, 200.0, 300.0)
TARGETS = {"inside_2sigma": (0.80, 0.92), "nees_median": (1.5, 3.5)}


def calibrate_all(vs: VolumeSet, cfg: CalibrationConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(errors (F, 3), R (F, 3, 3), accepted (F,)) of every frame of a volume set."""
    errs, covs, ok = [], [], []
    for k in range(len(vs.frame)):
        c = calibrate_volume(vs.scores[k], vs.valid[k], vs.rotations_deg, vs.mpp, vs.prior[k], vs.prior_cov, cfg)
        e = c.xy_yaw - vs.truth[k]
        e[2] = wrap_angle_rad(e[2])
        errs.append(e)
        covs.append(c.cov)
        ok.append(c.accepted)
    return np.array(errs), np.array(covs), np.array(ok)


def log_density(errs: np.ndarray, covs: np.ndarray) -> float:
    """Mean log-density of the truth under N(z, R), the position block (a proper score of accuracy and honesty)."""
    C = covs[:, :2, :2]
    m2 = np.einsum("ni,nij,nj->n", errs[:, :2], np.linalg.inv(C), errs[:, :2])
    return float(np.mean(-0.5 * m2 - 0.5 * np.log(np.linalg.det(C)) - math.log(2 * math.pi)))


def fit(sets: list[VolumeSet], base: CalibrationConfig) -> tuple[CalibrationConfig, list[dict]]:
    """The sharpness maximising the mean log-density over ``sets`` (scale 1), then the scale of R that puts 86.5 %
    of the accepted position errors inside their 2-sigma ellipses (acceptance depends on R: twice)."""
    rows = []
    for g in SHARPNESS_GRID:
        cfg = replace(base, sharpness=g, cov_scale=1.0)
        res = [calibrate_all(vs, cfg) for vs in sets]
        errs = np.concatenate([r[0] for r in res])
        covs = np.concatenate([r[1] for r in res])
        q = calibration_quality(errs, covs)
        rows.append({"sharpness": g, "log_density": log_density(errs, covs), **q})
        print(f"  gamma {g:6.1f}: log-density {rows[-1]['log_density']:8.3f}  inside 1/2/3 sigma "
              f"{q['inside_1sigma']:.2f}/{q['inside_2sigma']:.2f}/{q['inside_3sigma']:.2f}  "
              f"NEES median {q['nees_median']:.2f}")  # fmt: skip
    best = max(rows, key=lambda r: r["log_density"])
    cfg = replace(base, sharpness=best["sharpness"], cov_scale=1.0)
    for _ in range(2):
        res = [calibrate_all(vs, cfg) for vs in sets]
        errs = np.concatenate([r[0][r[2]] for r in res])
        covs = np.concatenate([r[1][r[2]] for r in res]) / cfg.cov_scale
        m2 = np.einsum("ni,nij,nj->n", errs[:, :2], np.linalg.inv(covs[:, :2, :2]), errs[:, :2])
        cfg = replace(cfg, cov_scale=round(float(np.quantile(m2, 0.865) / 4.0), 3))
    return cfg, rows


def volume_sets(model, cfg, drives, n_frames: int, seed: int) -> dict[str, VolumeSet]:
    return {name: collect_volumes(model, cfg, drives, n_frames, P, seed) for name, P in PRIORS.items()}


def evaluate(vs: VolumeSet, cfg: CalibrationConfig, styles: np.ndarray) -> dict:
    errs, covs, ok = calibrate_all(vs, cfg)
    pos = np.linalg.norm(errs[:, :2], axis=1)
    out = {"accepted_share": float(ok.mean()), "all": calibration_quality(errs, covs),
           "accepted": calibration_quality(errs[ok], covs[ok]),
           "rejected_within_1m": float(np.mean(pos[~ok] <= 1.0)) if (~ok).any() else None,
           "accepted_within_1m": float(np.mean(pos[ok] <= 1.0)) if ok.any() else None}  # fmt: skip
    for style in ("urban", "suburban", "rural"):
        m = ok & (styles == style)
        out[style] = calibration_quality(errs[m], covs[m])
    return out


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fit", action="store_true", help="fit gamma and the scale on the validation towns first")
    p.add_argument("--model", default=None, help="model file (default: the shipped model)")
    p.add_argument("--work", default=str(here.parent / "runs" / "bench_registration"), help="evaluation towns")
    p.add_argument("--val-work", default=str(here.parent / "runs" / "train"), help="validation towns (the recipe's)")
    p.add_argument("--out", default=str(here / "results" / "bench_calibration.json"))
    p.add_argument("--frames", type=int, default=366, help="evaluation frames per prior size")
    p.add_argument("--val-frames", type=int, default=180, help="validation frames per prior size (--fit)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    t0 = time.perf_counter()
    model, info = load_model(args.model)
    mcfg = model.cfg
    defaults = load_config(CalibrationConfig, "calibration.yaml")
    fitted, fit_rows = None, []
    if args.fit:
        tcfg = load_train_config()
        val_data = replace(tcfg.data, train=[])
        val_dirs = generate_towns(Path(args.val_work) / "towns", val_data, split="val")["val"]
        val_drives = build_cache(val_dirs, Path(args.val_work) / "cache", mcfg, progress=False)
        print(f"fitting on {len(val_drives)} validation towns")
        val_sets = volume_sets(model, mcfg, val_drives, args.val_frames, args.seed + 1)
        fitted, fit_rows = fit(list(val_sets.values()), defaults)
        print(f"fitted: sharpness {fitted.sharpness}, cov_scale {fitted.cov_scale}")
    data = TrainDataConfig(train=TOWNS, val=[], duration_s=60.0, sim_overrides=["render_every=10", "preview=false"])
    dirs = generate_towns(Path(args.work) / "towns", data, split="train")["train"]
    drives = build_cache(dirs, Path(args.work) / "cache", mcfg, progress=False)
    sets = volume_sets(model, mcfg, drives, args.frames, args.seed)
    configs = {"default": defaults, "paper (gamma 1, scale 1)": replace(defaults, sharpness=1.0, cov_scale=1.0)}
    if fitted is not None:
        configs["fitted"] = fitted
    results = {}
    for cname, cfg in configs.items():
        results[cname] = {}
        for pname, vs in sets.items():
            styles = np.array([str(d).split("_")[0] for d in vs.drive])
            results[cname][pname] = evaluate(vs, cfg, styles)

    print(f"\n{len(sets['tracking'].frame)} frames of {len(drives)} unseen towns per prior size")
    hdr = f"{'calibration':26s} {'prior':9s} {'accepted':>8s} {'1 sigma':>8s} {'2 sigma':>8s} {'3 sigma':>8s} "
    print(hdr + f"{'NEES med':>9s} {'NEES mean':>10s} {'all: 2 sigma':>13s}")
    for cname, per in results.items():
        for pname, r in per.items():
            a = r["accepted"]
            print(f"{cname:26s} {pname:9s} {r['accepted_share']:8.2f} {a['inside_1sigma']:8.2f} "
                  f"{a['inside_2sigma']:8.2f} {a['inside_3sigma']:8.2f} {a['nees_median']:9.2f} "
                  f"{a['nees_mean']:10.1f} {r['all']['inside_2sigma']:13.2f}")  # fmt: skip
    checks = {}
    for pname, r in results["default"].items():
        a = r["accepted"]
        for k, (lo, hi) in TARGETS.items():
            checks[f"default {pname} accepted {k} in [{lo}, {hi}]"] = bool(lo <= a[k] <= hi)
    print()
    for k, v in checks.items():
        print(f"{k}: {'PASS' if v else 'FAIL'}")
    write_json_atomic(args.out, {
        "benchmark": "bench_calibration",
        "model": args.model or "shipped",
        "model_info": info,
        "towns": [asdict(t) for t in TOWNS],
        "priors": {k: np.sqrt(np.diag(v)).tolist() for k, v in PRIORS.items()},
        "configs": {k: asdict(v) for k, v in configs.items()},
        "fit": fit_rows,
        "results": results,
        "targets": TARGETS,
        "checks": checks,
        "wall_s": time.perf_counter() - t0,
    })  # fmt: skip
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
