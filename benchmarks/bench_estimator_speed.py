"""Estimator speed on a long synthetic drive (10 Hz measurements, 100 Hz IMU).

- iSAM2 (fixed lag, configs/estimators/isam2.yaml): per-update time p50 and p95 around step 1,000 and around
  step 10,000 (200 updates each); target: within 1.5 times of each other (bounded cost). Both the smoother
  update alone and the whole ``step`` (preintegration, factors, update, estimate and marginal covariance).
- Batch (configs/estimators/batch.yaml): LM time for 10,000 poses, and the marginal covariances separately.
- EKF (configs/estimators/ekf.yaml): updates (``step`` with a measurement) per second.

    /work/venv/bin/python benchmarks/bench_estimator_speed.py [--out ...] [--steps 10100]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_sim_registration import imu_overrides, sim_drive  # noqa: E402

from geoloc.config import load_config  # noqa: E402
from geoloc.io.atomic import write_text_atomic  # noqa: E402
from geoloc.sim.imu import ImuNoiseConfig  # noqa: E402
from geoloc.types import ImuSamples  # noqa: E402
from runners._estimators import StartConfig, build_estimator, load_estimator_config, prepare_inputs  # noqa: E402

WINDOW = 100  # updates on each side of the step of interest


def drive_estimator(est, inputs, n_steps: int, desc: str) -> np.ndarray:
    """Steps ``est`` through the first ``n_steps`` measurements; returns the wall time of each step, seconds."""
    est.initialize(inputs.t0_s, inputs.initial)
    imu = inputs.imu
    j = int(np.searchsorted(imu.t_s, inputs.t0_s, side="left"))
    times = np.zeros(n_steps)
    for i, m in enumerate(tqdm(inputs.measurements[:n_steps], desc=desc, unit="step", leave=False)):
        k = int(np.searchsorted(imu.t_s, m.t_s, side="right"))
        est.add_imu(ImuSamples(imu.t_s[j:k], imu.accel_mps2[j:k], imu.gyro_radps[j:k]))
        j = k
        t = time.perf_counter()
        est.step(m.t_s, m)
        times[i] = time.perf_counter() - t
    return times


def percentiles_ms(x: np.ndarray, at: int) -> dict:
    w = x[max(at - WINDOW, 0) : at + WINDOW]
    return {"p50_ms": float(np.median(w) * 1e3), "p95_ms": float(np.percentile(w, 95) * 1e3), "n": len(w)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_estimator_speed.json"))
    parser.add_argument("--steps", type=int, default=10_000 + WINDOW, help="iSAM2 steps (>= 10,000 + 100)")
    parser.add_argument("--batch-poses", type=int, default=10_000)
    args = parser.parse_args(argv)
    late = min(10_000, args.steps - WINDOW)

    t = time.perf_counter()
    drive = sim_drive(seed=5, duration_s=args.steps / 10.0 + 1.0, outlier_fraction=0.0)
    inputs = prepare_inputs(drive, load_config(StartConfig, None, ["sigma_xy_m=0.5", "sigma_yaw_deg=0.5"]))
    print(f"simulated {len(inputs.measurements)} measurements in {time.perf_counter() - t:.1f} s")
    extra = imu_overrides(ImuNoiseConfig())
    result: dict = {"benchmark": "bench_estimator_speed", "steps": args.steps}

    isam2 = build_estimator("isam2", load_estimator_config("isam2", None, extra))
    step_s = drive_estimator(isam2, inputs, args.steps, "isam2")
    update_s = np.asarray(isam2.update_times_s[1:])
    res_isam2 = {
        "lag_s": isam2.cfg.isam2.lag_s,
        "update_at_1000": percentiles_ms(update_s, 1000),
        f"update_at_{late}": percentiles_ms(update_s, late),
        "step_at_1000": percentiles_ms(step_s, 1000),
        f"step_at_{late}": percentiles_ms(step_s, late),
        "fallbacks": len(isam2.fallbacks),
    }
    ratio = res_isam2[f"update_at_{late}"]["p50_ms"] / res_isam2["update_at_1000"]["p50_ms"]
    ratio95 = res_isam2[f"update_at_{late}"]["p95_ms"] / res_isam2["update_at_1000"]["p95_ms"]
    res_isam2["ratio_p50"], res_isam2["ratio_p95"] = ratio, ratio95
    res_isam2["bounded"] = bool(max(ratio, ratio95) <= 1.5)
    result["isam2"] = res_isam2

    n_batch = min(args.batch_poses, len(inputs.measurements))
    batch = build_estimator("batch", load_estimator_config("batch", None, extra))
    drive_estimator(batch, inputs, n_batch, "batch (collect)")
    t = time.perf_counter()
    r = batch.smooth()
    result["batch"] = {
        "poses": n_batch + 1,
        "total_s": time.perf_counter() - t,
        "optimize_s": r.optimize_s,
        "covariance_s": r.covariance_s,
        "lm_iterations": r.iterations,
    }

    ekf = build_estimator("ekf", load_estimator_config("ekf"))
    ekf_s = drive_estimator(ekf, inputs, args.steps, "ekf")
    result["ekf"] = {"updates_per_s": float(len(ekf_s) / ekf_s.sum()), "step_p50_ms": float(np.median(ekf_s) * 1e3)}

    print(f"\n{'':<28}{'p50 [ms]':>10}{'p95 [ms]':>10}")
    for key in ("update_at_1000", f"update_at_{late}", "step_at_1000", f"step_at_{late}"):
        print(f"iSAM2 {key:<22}{res_isam2[key]['p50_ms']:>10.3f}{res_isam2[key]['p95_ms']:>10.3f}")
    print(
        f"iSAM2 update ratio (step {late} / 1000): p50 {ratio:.2f}, p95 {ratio95:.2f} -> "
        f"{'PASS' if res_isam2['bounded'] else 'FAIL'} (<= 1.5)"
    )
    b = result["batch"]
    print(
        f"batch, {b['poses']} poses: LM {b['optimize_s']:.2f} s ({b['lm_iterations']} iterations), "
        f"marginals {b['covariance_s']:.2f} s"
    )
    print(f"EKF: {result['ekf']['updates_per_s']:.0f} updates/s")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
