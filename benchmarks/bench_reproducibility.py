"""Reproducibility across machines: the same seeds under the conditions that differ between CPUs, and what moves.

Two machines of this project (an Intel Xeon with AVX-512, an AMD EPYC with AVX2) run the same wheels with other
kernels: OpenBLAS picks its kernels by CPU (``DYNAMIC_ARCH``), numpy dispatches its loops by CPU (AVX-512 SVML for
float64 sin/cos/exp/log on Intel, glibc's libm elsewhere), numba compiles for the host CPU with fastmath, torch
and OpenBLAS size their thread pools by core count. Each *variant* below recreates one of these differences on
this machine, in a child process with its own environment:

=====================  =====================================================================================
variant                what differs
=====================  =====================================================================================
``default``            the environment as it is
``blas_prescott``      ``OPENBLAS_CORETYPE=Prescott``: SSE3 BLAS/LAPACK kernels, no FMA (another summation order)
``blas_sandybridge``   ``OPENBLAS_CORETYPE=Sandybridge``: AVX kernels without FMA
``numpy_no_avx2``      ``NPY_DISABLE_CPU_FEATURES=X86_V3``: numpy's baseline (SSE4) loops instead of AVX2/FMA
``numba_generic``      ``NUMBA_CPU_NAME=generic``: numba's machine code for a generic x86-64 (no AVX, no FMA)
``numba_no_fastmath``  every numba kernel compiled without fastmath (no reassociation, no contraction)
``one_thread``         one thread for OpenBLAS, numba's parallel loops and torch's intra-op pool
``inputs_1ulp``        every IMU sample and lidar point moved by one ULP at random: the size of the difference
                       between numpy's AVX-512 SVML trigonometry (Intel) and glibc's (elsewhere), which this
                       machine cannot run (not with ``--suite``: the suite makes its own inputs)
=====================  =====================================================================================

Each variant computes, for the seeds ``--seeds`` (60 s drives; the default 7, 1, 2 are the test suite's):

- SHA-256 fingerprints of the simulated inputs: motion, IMU and (x, y, yaw) measurements of every seed; the files
  of one tiny simulated town drive (lidar scans, camera images, aerial tiles);
- the mean APE of every estimator (shipped configs) on each seed's clean, outlier (20 %), noisy-IMU (5x) and
  noisy-IMU-with-the-datasheet's-white-noise drives, and the GNC batch from the poisoned start: the figures the
  robustness tests assert;
- the KITTI headline of the test suite: held-out RMSE after the first fix, first 150 s of the gtsam wheel's logs,
  every 10th fix, ``--profile gtsam_kitti``;
- single-frame registration of the tiny town drive with the shipped model (position and yaw errors per frame).

The table gives, per figure group, the largest relative change from ``default`` over the variants next to the
spread of the same figures across seeds (coefficient of variation), and every ordering the tests assert with its
margin on each seed (a ratio: below 1 holds) and whether any variant moves it. ``--suite`` also runs the README's
test command under each variant.

Targets (exit 1 when missed): the simulated estimator inputs (motion, IMU, measurements) are bit-identical in every
variant but ``inputs_1ulp`` (no CPU-dependent kernel on their path); no variant moves an estimator figure by more
than 1e-6 relative (the seed spread is about 10 %); no variant flips a test-asserted ordering; with ``--suite``,
the suite passes under every variant.

    python benchmarks/bench_reproducibility.py [--seeds 7,1,2] [--variants default,blas_prescott,...]
        [--suite] [--out benchmarks/results/bench_reproducibility.json]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / "tests"))

VARIANTS: dict[str, dict[str, str]] = {
    "default": {},
    "blas_prescott": {"OPENBLAS_CORETYPE": "Prescott"},
    "blas_sandybridge": {"OPENBLAS_CORETYPE": "Sandybridge"},
    "numpy_no_avx2": {"NPY_DISABLE_CPU_FEATURES": "X86_V3"},
    "numba_generic": {"NUMBA_CPU_NAME": "generic"},
    "numba_no_fastmath": {"BENCH_REPRO_NO_FASTMATH": "1"},
    "one_thread": {"OPENBLAS_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"},
    "inputs_1ulp": {"BENCH_REPRO_ULP": "1"},
}
#: variants whose simulated estimator inputs differ on purpose
PERTURBED_INPUTS = ("inputs_1ulp",)
DURATION_S = 60.0
MAX_REL_CHANGE = 1e-6


def _sha(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def _one_ulp(a: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.where(rng.random(a.shape) < 0.5, np.nextafter(a, np.inf), np.nextafter(a, -np.inf)).astype(a.dtype)


# ---------------------------------------------------------------------------------------------------- the child


def _drive_figures(seed: int, ulp: bool) -> tuple[dict, dict]:
    """Fingerprints and figures of one seed's robustness drives (as tests/test_robustness.py makes them)."""
    from geoloc.experiment import load_run_configs, run_configs
    from geoloc.sim.faults import with_outliers
    from geoloc.sim.imu import ImuNoiseConfig, simulate_imu
    from geoloc.sim.measurements import simulate_pose_measurements
    from geoloc.sim.motion import random_drive_motion
    from geoloc.types import Drive, ImuSamples, PoseSeries

    motion = random_drive_motion(seed=seed, duration_s=DURATION_S)
    base = ImuNoiseConfig()
    imu = simulate_imu(motion, None, base, np.random.default_rng(seed + 1))
    clean = simulate_pose_measurements(motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(seed + 2))
    imu5 = simulate_imu(motion, None, base.scaled(white_noise=5.0, bias_rw=5.0), np.random.default_rng(seed + 1))
    if ulp:
        rng = np.random.default_rng(seed + 100)
        imu, imu5 = (ImuSamples(s.t_s, _one_ulp(s.accel_mps2, rng), _one_ulp(s.gyro_radps, rng)) for s in (imu, imu5))
    z = np.array([[*m.xy_m, m.yaw_rad, *m.cov.ravel()] for m in clean])
    prints = {
        f"seed{seed}/motion": _sha(motion.position_world_m, motion.rpy_rad, motion.angular_velocity_body_radps),
        f"seed{seed}/imu": _sha(imu.accel_mps2, imu.gyro_radps, imu5.accel_mps2, imu5.gyro_radps),
        f"seed{seed}/measurements": _sha(z),
    }
    t_gt = np.concatenate([[motion.t_s[0]], [m.t_s for m in clean]])
    poses = motion.at(t_gt).poses()
    gt = PoseSeries(poses.t_s, poses.T_world_body)
    outliers = with_outliers(clean, np.random.default_rng(1), 0.2)

    def ape(imu_, meas, names=("ekf", "isam2", "batch"), overrides=()):
        drive = Drive(name="d", imu=imu_, ground_truth=gt, measurements=meas)
        _, runs = run_configs(drive, load_run_configs(names, list(overrides)), progress=False)
        return {r.label: r.metrics.ape_mean_m for r in runs}

    datasheet = [
        f"{e}.graph.imu.{k}={getattr(base, k)}"
        for e in ("isam2", "batch")
        for k in ("accel_noise_density_mps2_rthz", "gyro_noise_density_radps_rthz")
    ]
    poisoned = ["batch.graph.constraints.nonholonomic_form=velocity", "batch.batch.initialization=measurements"]
    figures = {
        "clean": ape(imu, clean),
        "outliers": ape(imu, outliers),
        "noisy_imu": ape(imu5, clean),
        "noisy_imu_datasheet": ape(imu5, clean, ("isam2", "batch"), datasheet),
        "poisoned_start": ape(imu, outliers, ("batch",), poisoned),
        "poisoned_start_gnc": ape(imu, outliers, ("batch",), [*poisoned, "batch.batch.optimizer=gnc"]),
    }
    return prints, {f"seed{seed}/{k}/{label}": v for k, row in figures.items() for label, v in row.items()}


def _kitti_figures() -> dict:
    from geoloc.experiment import load_run_configs, run_configs
    from geoloc.io.gtsam_kitti import gtsam_kitti_drive
    from geoloc.metrics import evaluate_trajectory

    full = gtsam_kitti_drive(every_n=10)
    drive = full.slice_time(float(full.imu.t_s[0]), float(full.imu.t_s[0]) + 150.0)
    cfg = load_run_configs(("ekf", "isam2", "batch"), [], "gtsam_kitti")
    inputs, runs = run_configs(drive, cfg, progress=False)
    after = inputs.held_out_t_s[inputs.held_out_t_s > inputs.measurements[0].t_s]
    return {
        f"kitti/{r.label}": evaluate_trajectory(
            r.trajectory, inputs.ground_truth, cfg.metrics, t_eval_s=after
        ).ape_rmse_m
        for r in runs
    }


def _town(ulp: bool) -> tuple[dict, dict]:
    """The tiny town drive: its files' fingerprints and single-frame registration errors with the shipped model."""
    from train_fixtures import TINY_SIM  # imported here: after the child's numba patch, like every geoloc module

    from geoloc.sim.drive import load_simulation_config, simulate_drive
    from runners.cli import main as cli_main

    # the test suite's tiny town drive (tests/test_model_register.py's)
    tiny = ["seed=12", "style=suburban", *TINY_SIM]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "drive"
        simulate_drive(root, load_simulation_config("sim/default.yaml", tiny), progress=False)
        prints: dict[str, str] = {}
        for kind, pattern in (("lidar", "*.bin"), ("images", "*.png"), ("tiles", "*.jpg")):
            h = hashlib.sha256()
            for p in sorted(root.rglob(pattern)):
                h.update(p.read_bytes())
            prints[f"town/{kind}"] = h.hexdigest()[:16]
        if ulp:  # move every lidar coordinate by one ULP (float32), in place
            rng = np.random.default_rng(5)
            for p in sorted(root.rglob("velodyne_points/**/*.bin")):
                pts = np.fromfile(p, np.float32).reshape(-1, 4)
                pts[:, :3] = _one_ulp(pts[:, :3], rng)
                pts.tofile(p)
        out = Path(tmp) / "reg"
        if cli_main(["register", str(root), "--out", str(out), "--no-progress"]) != 0:
            raise RuntimeError("geoloc register failed on the tiny town drive")
        rows = [line.split(",") for line in (out / "registrations.csv").read_text().splitlines()]
    head = rows[0]
    ip, iy, frame = head.index("pos_err_m"), head.index("yaw_err_deg"), head.index("frame")
    figures = {}
    for r in rows[1:]:
        figures[f"town/frame{r[frame]}/pos_err_m"] = float(r[ip])
        figures[f"town/frame{r[frame]}/yaw_err_deg"] = float(r[iy])
    return prints, figures


def child(seeds: list[int], out: Path) -> None:
    if os.environ.get("BENCH_REPRO_NO_FASTMATH") == "1":  # before anything imports numba's decorators
        import _no_fastmath  # noqa: F401
    if os.environ.get("OMP_NUM_THREADS") == "1":
        import torch

        torch.set_num_threads(1)
    ulp = os.environ.get("BENCH_REPRO_ULP") == "1"
    t0 = time.perf_counter()
    prints, figures = {}, {}
    for seed in seeds:
        p, f = _drive_figures(seed, ulp)
        prints.update(p)
        figures.update(f)
        print(f"  seed {seed}: {time.perf_counter() - t0:.0f} s", flush=True)
    figures.update(_kitti_figures())
    p, f = _town(ulp)
    prints.update(p)
    figures.update(f)
    out.write_text(json.dumps({"fingerprints": prints, "figures": figures, "wall_s": time.perf_counter() - t0}))


# ---------------------------------------------------------------------------------------------------- the parent


def _env(variant: str, cache_root: Path) -> dict[str, str]:
    env = {**os.environ, **VARIANTS[variant]}
    if variant.startswith("numba_"):  # machine code of its own, not the default's cache
        env["NUMBA_CACHE_DIR"] = str(cache_root / variant)
    return env


#: orderings the tests assert: (name, numerator, denominator, bound); ratio = numerator / denominator < bound
def _orderings(seeds: list[int]) -> list[tuple[str, list[str], list[str], float]]:
    out = []
    for s in seeds:
        p = f"seed{s}/"
        for label in ("ekf", "isam2_online", "isam2_smoothed", "batch"):
            out.append((f"{p}outliers/{label} <= 1.5 x clean", [p + f"outliers/{label}"], [p + f"clean/{label}"], 1.5))
        out.append(
            (f"{p}outliers: isam2_online <= 1.25 x ekf", [p + "outliers/isam2_online"], [p + "outliers/ekf"], 1.25)
        )
        out.append(
            (f"{p}outliers: batch <= 0.8 x isam2_online", [p + "outliers/batch"], [p + "outliers/isam2_online"], 0.8)
        )
        out.append((f"{p}noisy_imu: batch < 0.8 x ekf", [p + "noisy_imu/batch"], [p + "noisy_imu/ekf"], 0.8))
        out.append(
            (f"{p}noisy_imu: isam2_smoothed < 0.8 x ekf", [p + "noisy_imu/isam2_smoothed"], [p + "noisy_imu/ekf"], 0.8)
        )
        out.append(
            (f"{p}poisoned start, GNC < 5 x clean batch", [p + "poisoned_start_gnc/batch"], [p + "clean/batch"], 5.0)
        )
    rows = ("isam2_online", "isam2_smoothed", "batch")
    for label in rows:  # over the seeds: the sum of the APEs
        out.append(
            (
                f"seeds: noisy_imu {label} < 0.95 x datasheet white noise",
                [f"seed{s}/noisy_imu/{label}" for s in seeds],
                [f"seed{s}/noisy_imu_datasheet/{label}" for s in seeds],
                0.95,
            )
        )
    out.append(
        (
            "seeds: noisy_imu isam2_online <= 1.15 x ekf",
            [f"seed{s}/noisy_imu/isam2_online" for s in seeds],
            [f"seed{s}/noisy_imu/ekf" for s in seeds],
            1.15,
        )
    )
    out.append(("kitti: isam2_online <= ekf", ["kitti/isam2_online"], ["kitti/ekf"], 1.0))
    return out


def _ratio(fig: dict, num: list[str], den: list[str]) -> float:
    return sum(fig[k] for k in num) / sum(fig[k] for k in den)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="7,1,2")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--suite", action="store_true", help="also run python -m pytest -q under each variant")
    parser.add_argument("--out", default=str(HERE / "results" / "bench_reproducibility.json"))
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    if args.child:
        child(seeds, Path(args.child))
        return 0
    variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        parser.error(f"unknown variants {unknown}; known: {', '.join(VARIANTS)}")
    if "default" not in variants:
        variants.insert(0, "default")

    t_start = time.perf_counter()
    results: dict[str, dict] = {}
    suite: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for v in variants:
            print(f"variant {v} {VARIANTS[v] or ''}", flush=True)
            out = Path(tmp) / f"{v}.json"
            cmd = [sys.executable, __file__, "--seeds", args.seeds, "--child", str(out)]
            subprocess.run(cmd, env=_env(v, Path(tmp)), check=True)
            results[v] = json.loads(out.read_text())
            if args.suite and v not in PERTURBED_INPUTS:  # (the suite makes its own inputs)
                t0 = time.perf_counter()
                env = _env(v, Path(tmp))
                cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"]
                if env.get("BENCH_REPRO_NO_FASTMATH") == "1":
                    env["PYTHONPATH"] = os.pathsep.join([str(HERE), env.get("PYTHONPATH", "")])
                    cmd += ["-p", "_no_fastmath"]
                proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
                last = (proc.stdout.strip().splitlines() or [""])[-1]
                suite[v] = {"returncode": proc.returncode, "summary": last, "wall_s": time.perf_counter() - t0}
                print(f"  suite: {last}", flush=True)

    ref = results["default"]
    checks: dict[str, bool] = {}
    # 1. fingerprints
    print(f"\ninput fingerprints against default (seeds {seeds}):")
    print(f"{'variant':<20}{'estimator inputs':>20}  town files")
    for v in variants:
        fp, fp0 = results[v]["fingerprints"], ref["fingerprints"]
        est = [k for k in fp0 if not k.startswith("town/") and fp[k] != fp0[k]]
        town = [k for k in fp0 if k.startswith("town/") and fp[k] != fp0[k]]
        print(f"{v:<20}{'identical' if not est else f'{len(est)} differ':>20}  {', '.join(town) or 'identical'}")
        if v not in PERTURBED_INPUTS:
            checks[f"{v}: estimator inputs bit-identical"] = not est
    # 2. figures: change across variants against the spread across seeds
    groups = {
        "robustness drives": lambda k: k.startswith("seed"),
        "KITTI headline": lambda k: k.startswith("kitti/"),
        "town registration": lambda k: k.startswith("town/"),
    }
    keys0 = ref["figures"]
    spread = {}
    for g, sel in groups.items():
        by_row: dict[str, list[float]] = {}
        for k, val in keys0.items():
            if sel(k) and k.startswith("seed"):
                by_row.setdefault(k.split("/", 1)[1], []).append(val)
        cvs = [float(np.std(x) / np.mean(x)) for x in by_row.values() if len(x) > 1 and np.mean(x) > 0]
        spread[g] = float(np.median(cvs)) if cvs else None
    print("\nlargest change from default (relative; the town's position errors in metres, absolute):")
    print(f"{'variant':<20}" + "".join(f"{g:>20}" for g in groups))
    moves: dict[str, dict[str, float]] = {}
    for v in variants:
        moves[v] = {}
        for g, sel in groups.items():
            d = []
            for k, val0 in keys0.items():
                if not sel(k):
                    continue
                val = results[v]["figures"].get(k, math.nan)
                d.append(abs(val - val0) if g == "town registration" else abs(val - val0) / abs(val0))
            moves[v][g] = float(np.nanmax(d)) if d else math.nan
        print(f"{v:<20}" + "".join(f"{moves[v][g]:>20.2e}" for g in groups))
        if v not in PERTURBED_INPUTS:
            checks[f"{v}: estimator figures within {MAX_REL_CHANGE:g}"] = (
                moves[v]["robustness drives"] <= MAX_REL_CHANGE
            )
            checks[f"{v}: KITTI figures within {MAX_REL_CHANGE:g}"] = moves[v]["KITTI headline"] <= MAX_REL_CHANGE
    print(
        "spread across seeds (median coefficient of variation of a figure): "
        + ", ".join(f"{g} {s:.1%}" for g, s in spread.items() if s is not None)
    )
    # 3. orderings
    print("\norderings the tests assert (ratio < bound holds; default, and the range over variants):")
    orderings = []
    for name, num, den, bound in _orderings(seeds):
        r = {v: _ratio(results[v]["figures"], num, den) for v in variants}
        holds = {v: r[v] < bound for v in variants}
        orderings.append({"name": name, "bound": bound, "ratio": r, "holds": holds})
        flips = len(set(holds.values())) > 1
        checks[f"{name}: no variant flips it"] = not flips
        lo, hi = min(r.values()), max(r.values())
        mark = "holds" if holds["default"] else "FAILS"
        print(f"  {name:<62} {r['default']:.4f} < {bound:<5g} {mark}  [{lo:.6f}, {hi:.6f}]")
    for v, s in suite.items():
        checks[f"{v}: test suite passes"] = s["returncode"] == 0

    failed = [k for k, ok in checks.items() if not ok]
    print(f"\n{len(checks) - len(failed)} of {len(checks)} goals met" + ("" if not failed else "; missed:"))
    for k in failed:
        print(f"  {k}")
    from geoloc.io.atomic import write_json_atomic

    write_json_atomic(
        args.out,
        {
            "benchmark": "bench_reproducibility",
            "seeds": seeds,
            "variants": {v: VARIANTS[v] for v in variants},
            "wall_s": time.perf_counter() - t_start,
            "fingerprints": {v: results[v]["fingerprints"] for v in variants},
            "largest_change": moves,
            "seed_spread_cv": spread,
            "orderings": orderings,
            "suite": suite,
            "figures": {v: results[v]["figures"] for v in variants},
            "checks": checks,
            "passed": not failed,
        },
    )
    return 0 if not failed else 1


if __name__ == "__main__":
    sys.exit(main())
