"""Calibration of registrations (paper III-F): are the covariances R honest on towns never seen?

Frames are registered with the search centred on a prior drawn from N(truth, Sigma_prior) (what an estimator's
prediction is, when its covariance is right), at two prior sizes: ``tracking`` (1.4 m, 1.4 deg: the loop's
prediction plus its 1 m / 1 deg floor) and ``wide`` (4 m, 3 deg: after an outage). Each score volume is calibrated
with the prior (geoloc.calibration); the errors of z are checked against R per town style: the share inside the
1, 2 and 3 sigma ellipses (ideal 39 / 86 / 99 %; a registration that leaves a direction unmeasured is checked in
the directions it measures, against the quantiles of its own degrees of freedom) and the NEES (ideal median 2.37),
over the accepted registrations; how many are accepted, how many measure the position in both directions, and how
far off the others are along the road.

``--fit`` first fits the calibration on the *validation* towns of configs/train/default.yaml (never the
evaluation towns): the sharpness gamma of L ~ (S + 1)^gamma that maximises the mean log-density of the truth
under N(z, R) in the measured directions, then the scale of cov(L) that puts 86.5 % of the accepted errors inside
their 2-sigma ellipses; it prints them (configs/calibration.yaml holds the defaults). Without ``--fit`` the
defaults are evaluated, with the paper's gamma = 1 and the earlier calibration (the posterior less the prior,
``legacy``) beside them.

Evaluation towns: seeds 3001-3006 (those of bench_registration) unless ``--towns``. Goal: on the held-out towns,
with the defaults, for every style and both prior sizes, the accepted registrations' 2-sigma coverage within
[80, 95] % and their median NEES within [1.0, 3.5]. Exits 1 when missed.

    python benchmarks/bench_calibration.py [--fit] [--model PATH] [--work runs/bench_registration] [--towns ...]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._legacy_calibration import LegacyConfig, legacy_calibrate  # noqa: E402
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
    "tracking": np.diag([1.4, 1.4, math.radians(1.4)]) ** 2,
    "wide": np.diag([4.0, 4.0, math.radians(3.0)]) ** 2,
}
SHARPNESS_GRID = (1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0, 150.0, 200.0, 300.0)
SCALE_GRID = tuple(np.round(np.geomspace(0.1, 3.0, 31), 3))
TARGETS = {"inside_2sigma": (0.80, 0.95), "nees_median": (1.0, 3.5)}
STYLES = ("urban", "suburban", "rural")


@dataclass(frozen=True, eq=False)
class Calibrated:
    """Every frame of a volume set through one calibration: errors (F, 3), R (F, 3, 3), accepted (F,), measured
    degrees of freedom of the position (F,) and of (x, y, yaw) (F,), along-road errors (F,)."""

    errs: np.ndarray
    covs: np.ndarray
    ok: np.ndarray
    dof_xy: np.ndarray
    dof: np.ndarray
    along_m: np.ndarray

    def quality(self, mask: np.ndarray) -> dict:
        return calibration_quality(self.errs[mask], self.covs[mask], self.dof_xy[mask], self.dof[mask])


def calibrate_all(vs: VolumeSet, cfg: CalibrationConfig | LegacyConfig) -> Calibrated:
    """Every frame of a volume set through ``cfg`` (the legacy transform for a :class:`LegacyConfig`)."""
    fn = legacy_calibrate if isinstance(cfg, LegacyConfig) else calibrate_volume
    errs, covs, ok, dof_xy, dof, along = [], [], [], [], [], []
    for k in range(len(vs.frame)):
        c = fn(vs.scores[k], vs.valid[k], vs.rotations_deg, vs.mpp, vs.prior[k], vs.prior_cov, cfg)
        e = c.xy_yaw - vs.truth[k]
        e[2] = wrap_angle_rad(e[2])
        errs.append(e)
        covs.append(c.cov)
        ok.append(c.accepted)
        dof_xy.append(2 if c.position_measured else 1)
        dof.append(3 - c.unmeasured)
        yaw = vs.truth[k][2]
        along.append(e[0] * math.cos(yaw) + e[1] * math.sin(yaw))
    return Calibrated(*(np.array(a) for a in (errs, covs, ok, dof_xy, dof, along)))


def log_density(r: Calibrated) -> float:
    """Mean log-density of the truth under N(z, R) in the measured directions of the position, over every frame (a
    proper score of accuracy and honesty; an unmeasured direction scores as a uniform draw over the search)."""
    C = r.covs[:, :2, :2]
    w, V = np.linalg.eigh(C)
    proj = np.einsum("nji,nj->ni", V, r.errs[:, :2])  # errors along each eigen-direction
    measured = w < 1e3
    span = 24.5  # metres: a uniform draw over the search
    ld = np.where(measured, -0.5 * proj**2 / w - 0.5 * np.log(2 * math.pi * w), -math.log(span))
    return float(np.mean(ld.sum(axis=1)))


def coverage_2sigma(r: Calibrated) -> float:
    return r.quality(r.ok)["inside_2sigma"]


def fit(sets: list[VolumeSet], base: CalibrationConfig) -> tuple[CalibrationConfig, list[dict]]:
    """The sharpness maximising the mean log-density over ``sets`` (scale 1), then the scale of cov(L) whose
    accepted registrations' 2-sigma coverage is nearest 86.5 % (the scale is applied before the floor and
    acceptance depends on it: searched, not solved)."""
    rows = []
    for g in SHARPNESS_GRID:
        cfg = replace(base, sharpness=g, cov_scale=1.0)
        res = [calibrate_all(vs, cfg) for vs in sets]
        cat = {k: np.concatenate([getattr(r, k) for r in res]) for k in ("errs", "covs", "dof_xy", "dof")}
        q = calibration_quality(cat["errs"], cat["covs"], cat["dof_xy"], cat["dof"])
        rows.append({"sharpness": g, "log_density": float(np.mean([log_density(r) for r in res])), **q})
        print(f"  gamma {g:6.1f}: log-density {rows[-1]['log_density']:8.3f}  inside 1/2/3 sigma "
              f"{q['inside_1sigma']:.2f}/{q['inside_2sigma']:.2f}/{q['inside_3sigma']:.2f}  "
              f"NEES median {q['nees_median']:.2f}  position measured {q['position_measured']:.2f}")  # fmt: skip
    best = max(rows, key=lambda r: r["log_density"])
    cover = {}
    for scale in SCALE_GRID:
        cfg = replace(base, sharpness=best["sharpness"], cov_scale=float(scale))
        res = [calibrate_all(vs, cfg) for vs in sets]
        cover[float(scale)] = float(np.mean([coverage_2sigma(r) for r in res]))
    scale = min(cover, key=lambda k: abs(cover[k] - 0.865))
    print(f"  cov_scale {scale}: 2-sigma coverage {cover[scale]:.3f}")
    return replace(base, sharpness=best["sharpness"], cov_scale=scale), rows


def volume_sets(model, cfg, drives, n_frames: int, seed: int) -> dict[str, VolumeSet]:
    return {name: collect_volumes(model, cfg, drives, n_frames, P, seed) for name, P in PRIORS.items()}


def evaluate(vs: VolumeSet, cfg: CalibrationConfig | LegacyConfig, styles: np.ndarray) -> dict:
    """Per style and over all: acceptance, the accepted registrations' quality, how many measure the position,
    and the errors of those that do and of those that leave a direction unmeasured."""
    r = calibrate_all(vs, cfg)
    pos = np.linalg.norm(r.errs[:, :2], axis=1)
    out = {}
    for style in (*STYLES, "all"):
        m = np.ones(len(pos), bool) if style == "all" else styles == style
        full, part = m & r.ok & (r.dof_xy == 2), m & r.ok & (r.dof_xy == 1)
        out[style] = {
            "frames": int(m.sum()),
            "accepted_share": float(r.ok[m].mean()),
            "accepted": r.quality(m & r.ok),
            "position_measured_share": float(full.sum() / max(m.sum(), 1)),
            "measured_within_1m": float(np.mean(pos[full] <= 1.0)) if full.any() else None,
            "measured_over_3m": float(np.mean(pos[full] > 3.0)) if full.any() else None,
            "partial_along_median_m": float(np.median(np.abs(r.along_m[part]))) if part.any() else None,
            "rejected_within_1m": float(np.mean(pos[m & ~r.ok] <= 1.0)) if (m & ~r.ok).any() else None,
        }
    return out


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fit", action="store_true", help="fit gamma and the scale on the validation towns first")
    p.add_argument("--model", default=None, help="model file (default: the shipped model)")
    p.add_argument("--work", default=str(here.parent / "runs" / "bench_registration"), help="evaluation towns")
    p.add_argument("--val-work", default=str(here.parent / "runs" / "train"), help="validation towns (the recipe's)")
    p.add_argument("--out", default=str(here / "results" / "bench_calibration.json"))
    p.add_argument("--towns", default=None, metavar="SEED:STYLE,...", help="other evaluation towns (seeds >= 3000)")
    p.add_argument("--frames", type=int, default=366, help="evaluation frames per prior size")
    p.add_argument("--val-frames", type=int, default=180, help="validation frames per prior size (--fit)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    towns = TOWNS
    if args.towns:
        towns = [TownSpec(int(t.split(":")[0]), t.split(":")[1]) for t in args.towns.split(",")]
        if any(t.seed < 3000 for t in towns):
            raise SystemExit("--towns: seeds below 3000 are training and validation seeds")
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
    data = TrainDataConfig(train=towns, val=[], duration_s=60.0, sim_overrides=["render_every=10", "preview=false"])
    dirs = generate_towns(Path(args.work) / "towns", data, split="train")["train"]
    drives = build_cache(dirs, Path(args.work) / "cache", mcfg, progress=False)
    sets = volume_sets(model, mcfg, drives, args.frames, args.seed)
    configs: dict = {"default": defaults, "paper (gamma 1, scale 1)": replace(defaults, sharpness=1.0, cov_scale=1.0),
                     "legacy (posterior less prior)": LegacyConfig()}  # fmt: skip
    if fitted is not None:
        configs["fitted"] = fitted
    results = {}
    for cname, cfg in configs.items():
        results[cname] = {}
        for pname, vs in sets.items():
            styles = np.array([str(d).split("_")[0] for d in vs.drive])
            results[cname][pname] = evaluate(vs, cfg, styles)

    print(f"\n{len(sets['tracking'].frame)} frames of {len(drives)} unseen towns per prior size")
    print(f"{'calibration':30s} {'prior':9s} {'style':9s} {'accepted':>8s} {'1 sigma':>8s} {'2 sigma':>8s} "
          f"{'3 sigma':>8s} {'NEES med':>9s} {'position':>9s} {'<=1 m':>6s} {'>3 m':>6s} "
          f"{'partial: along':>15s}")  # fmt: skip
    for cname, per in results.items():
        for pname, r in per.items():
            for style in (*STYLES, "all"):
                x, a = r[style], r[style]["accepted"]
                if not a.get("frames"):
                    continue
                fmt = lambda v: "" if v is None else f"{v:.2f}"  # noqa: E731
                print(f"{cname:30s} {pname:9s} {style:9s} {x['accepted_share']:8.2f} {a['inside_1sigma']:8.2f} "
                      f"{a['inside_2sigma']:8.2f} {a['inside_3sigma']:8.2f} {a['nees_median']:9.2f} "
                      f"{x['position_measured_share']:9.2f} {fmt(x['measured_within_1m']):>6s} "
                      f"{fmt(x['measured_over_3m']):>6s} {fmt(x['partial_along_median_m']):>15s}")  # fmt: skip
    checks = {}
    for pname, r in results["default"].items():
        for style in STYLES:
            a = r[style]["accepted"]
            if not a.get("frames"):
                continue
            for k, (lo, hi) in TARGETS.items():
                checks[f"default {pname} {style}: accepted {k} in [{lo}, {hi}]"] = bool(lo <= a[k] <= hi)
    print()
    for k, v in checks.items():
        print(f"{k}: {'PASS' if v else 'FAIL'} ")
    write_json_atomic(args.out, {
        "benchmark": "bench_calibration",
        "model": args.model or "shipped",
        "model_info": info,
        "towns": [asdict(t) for t in towns],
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
