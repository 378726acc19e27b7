"""Estimator speed on a long synthetic drive (10 Hz measurements, 100 Hz IMU).

- iSAM2 (fixed lag, configs/estimators/isam2.yaml): per-update time p50, mean and p95 around step 1,000 and
  around step 10,000 (1,000 updates each); target: p50 and mean within 1.5 times of each other (bounded cost).
  The p95 is reported, not checked: iSAM2 relinearizes at every 10th update, so a window's p95 is the tail of
  the relinearizing updates, whose cost follows what the vehicle does there (3.0 to 5.3 ms in windows around
  steps 1,000 to 10,000 of this drive, with no trend, where the p50 stays at 1.5-2.0 ms). Both the smoother
  update alone and the whole ``step`` (preintegration, factors, update, estimate and marginal covariance); the
  window around step 1,000 comes from a second, fresh run right after the long one (so both windows are timed
  within seconds of each other; the long run's own early window is recorded too), in
  wall time and in the process's CPU time. The pass/fail verdict is on CPU time: on the shared 2-core machine
  other jobs preempt the benchmark and inflate the wall-time p95 at random; the CPU time of a step is the
  estimator's own cost. The load average is recorded with the result.
- Batch (configs/estimators/batch.yaml): the whole work of smoothing 10,001 poses (stepping: IMU preintegration and
  the gated EKF that gives the start; then the graphs, LM and the marginal covariances), against the peer built
  here in the same run: plain GTSAM Levenberg-Marquardt on the same IMU and measurement factors from the same start
  (batch's initial values, handed over untimed), the IMU preintegrated sample by sample as GTSAM's examples do.
  Target (issue 23): batch's whole work at most 2x the peer's (its factors built and LM). Both solutions are
  compared with the ground truth (mean APE).
- EKF (configs/estimators/ekf.yaml): updates (``step`` with a measurement) per second.

    python benchmarks/bench_estimator_speed.py [--out ...] [--steps 10500] [--seed 5]

Exits 1 when iSAM2's cost is not bounded or batch misses the 2x target.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _machine import cpu_name  # noqa: E402
from bench_sim_registration import sim_drive  # noqa: E402

from factors.graph import GraphBuilder  # noqa: E402
from factors.imu import preintegration_params  # noqa: E402
from factors.registration import pose_measurement_factor  # noqa: E402
from geoloc.config import load_config  # noqa: E402
from geoloc.estimation.driver import EpochDriver  # noqa: E402
from geoloc.estimation.interface import Trajectory  # noqa: E402
from geoloc.estimation.registry import build  # noqa: E402
from geoloc.experiment import StartConfig, prepare_inputs  # noqa: E402
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.metrics import evaluate_trajectory  # noqa: E402

WINDOW = 500  # updates on each side of the step of interest
BATCH_TARGET_RATIO = 2.0  # batch's whole work over the plain-GTSAM peer's, at most


def drive_estimator(est, inputs, n_steps: int, desc: str) -> tuple[np.ndarray, np.ndarray]:
    """Steps ``est`` through the first ``n_steps`` measurements with the epoch driver (the IMU handed over before
    each timed step); returns the wall and the CPU time of each step, seconds, shapes (n_steps,)."""
    driver = EpochDriver(est, inputs.initial, inputs.t0_s)
    driver.push_imu(inputs.imu)
    wall, cpu = np.zeros(n_steps), np.zeros(n_steps)
    for i, m in enumerate(tqdm(inputs.measurements[:n_steps], desc=desc, unit="step", leave=False)):
        driver.feed_imu(m.t_s)
        t, c = time.perf_counter(), time.process_time()
        driver.step(m.t_s, m)
        wall[i], cpu[i] = time.perf_counter() - t, time.process_time() - c
    return wall, cpu


def plain_gtsam_lm(batch, inputs, n_epochs: int) -> tuple[dict, Trajectory]:
    """The peer: GTSAM's Levenberg-Marquardt on the IMU and measurement factors of ``n_epochs`` epochs, from
    batch's start.

    What a user of plain GTSAM writes: a ``CombinedImuFactor`` between consecutive epochs, each sample's reading
    held until the next (``integrateMeasurement`` per sample, as GTSAM's ImuFactorsExample), the same measurement
    factors (factors.registration, the config's kernel) and the same epoch-0 priors; no height, attitude or
    non-holonomic constraint, a single pass, no marginals. Timed: building the factors and LM.

    Returns:
        (timings, iterations and errors; the solution's poses, zero covariances).
    """
    cfg = batch.cfg
    start = batch.initial_values()  # handed over, not timed
    t_epochs = np.array([inputs.t0_s] + [m.t_s for m in inputs.measurements[:n_epochs]])
    t0 = time.perf_counter()
    params = preintegration_params(cfg.graph.imu)
    graph, _, _ = GraphBuilder(cfg.graph).initial(inputs.t0_s, inputs.initial)
    t_imu, acc, gyr = inputs.imu.t_s, inputs.imu.accel_mps2, inputs.imu.gyro_radps
    i = max(int(np.searchsorted(t_imu, t_epochs[0], side="right")) - 1, 0)  # the sample held at the cursor
    zero_bias = gtsam.imuBias.ConstantBias()
    for k in range(1, n_epochs + 1):
        pim = gtsam.PreintegratedCombinedMeasurements(params, zero_bias)
        cursor = t_epochs[k - 1]
        while cursor < t_epochs[k]:
            while i + 1 < len(t_imu) and t_imu[i + 1] <= cursor:
                i += 1
            t_next = min(t_imu[i + 1], t_epochs[k]) if i + 1 < len(t_imu) else t_epochs[k]
            pim.integrateMeasurement(acc[i], gyr[i], t_next - cursor)
            cursor = t_next
        graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pim))
        m = inputs.measurements[k - 1]
        graph.add(pose_measurement_factor(X(k), m, start.atPose3(X(k)).z(), cfg.graph.measurement))
    t1 = time.perf_counter()
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(cfg.batch.max_iterations)
    lm.setRelativeErrorTol(cfg.batch.relative_error_tol)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, start, lm)
    values = optimizer.optimize()
    t2 = time.perf_counter()
    T = np.stack([values.atPose3(X(k)).matrix() for k in range(n_epochs + 1)])
    result = {
        "whole_s": t2 - t0,
        "build_s": t1 - t0,
        "optimize_s": t2 - t1,
        "lm_iterations": int(optimizer.iterations()),
        "initial_error": float(graph.error(start)),
        "final_error": float(graph.error(values)),
    }
    return result, Trajectory(t_epochs, T, np.zeros((len(T), 3, 3)), "plain_gtsam_lm")


def percentiles_ms(x: np.ndarray, at: int) -> dict:
    w = x[max(at - WINDOW, 0) : at + WINDOW]
    return {"p50_ms": float(np.median(w) * 1e3), "mean_ms": float(np.mean(w) * 1e3),
            "p95_ms": float(np.percentile(w, 95) * 1e3), "n": len(w)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_estimator_speed.json"))
    parser.add_argument("--steps", type=int, default=10_000 + WINDOW, help="iSAM2 steps (>= 10,000 + 500)")
    parser.add_argument("--batch-poses", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=5, help="the simulated drive (default 5; others for rechecks)")
    args = parser.parse_args(argv)
    late = min(10_000, args.steps - WINDOW)

    t = time.perf_counter()
    drive = sim_drive(seed=args.seed, duration_s=args.steps / 10.0 + 1.0, outlier_fraction=0.0)
    inputs = prepare_inputs(drive, load_config(StartConfig, None, ["sigma_xy_m=0.5", "sigma_yaw_deg=0.5"]))
    print(f"simulated {len(inputs.measurements)} measurements in {time.perf_counter() - t:.1f} s")
    result: dict = {"benchmark": "bench_estimator_speed", "steps": args.steps, "seed": args.seed}

    def isam2_series(n_steps: int) -> tuple[dict, object]:
        est = build("isam2")
        step_s, step_cpu_s = drive_estimator(est, inputs, n_steps, "isam2")
        upd, upd_cpu = np.asarray(est.update_times_s[1:]), np.asarray(est.update_cpu_times_s[1:])
        return {"update": upd, "step": step_s, "update_cpu": upd_cpu, "step_cpu": step_cpu_s}, est

    series, isam2 = isam2_series(args.steps)
    # the early window again, from a fresh smoother run right after: the machine's own speed drifts over a run
    # (up to 2x within an hour on the shared machines), which a window 9,000 steps earlier would carry
    rerun, _ = isam2_series(1000 + WINDOW)
    res_isam2: dict = {"lag_s": isam2.cfg.isam2.lag_s, "fallbacks": len(isam2.fallbacks)}
    for name, x in series.items():
        early, late_ = percentiles_ms(rerun[name], 1000), percentiles_ms(x, late)
        res_isam2[f"{name}_at_1000"], res_isam2[f"{name}_at_{late}"] = early, late_
        res_isam2[f"{name}_at_1000_same_run"] = percentiles_ms(x, 1000)
        res_isam2[f"{name}_ratio_p50"] = late_["p50_ms"] / early["p50_ms"]
        res_isam2[f"{name}_ratio_p95"] = late_["p95_ms"] / early["p95_ms"]
        res_isam2[f"{name}_ratio_mean"] = late_["mean_ms"] / early["mean_ms"]
    ratio, ratio95 = res_isam2["update_ratio_p50"], res_isam2["update_ratio_p95"]
    res_isam2["ratio_p50"], res_isam2["ratio_p95"] = ratio, ratio95  # wall time of the update
    cpu_ratios = [res_isam2[f"{n}_ratio_{p}"] for n in ("update_cpu", "step_cpu") for p in ("p50", "mean")]
    res_isam2["bounded"] = bool(max(cpu_ratios) <= 1.5)
    res_isam2["bounded_wall"] = bool(max(ratio, ratio95) <= 1.5)
    result["isam2"] = res_isam2
    result["load_average_1_5_15"] = list(os.getloadavg())

    n_batch = min(args.batch_poses, len(inputs.measurements))
    batch = build("batch")
    t_collect = time.perf_counter()
    drive_estimator(batch, inputs, n_batch, "batch (collect)")
    t = time.perf_counter()
    r = batch.smooth()
    t_end = time.perf_counter()
    result["batch"] = {
        "poses": n_batch + 1,
        "whole_s": t_end - t_collect,  # what `geoloc smooth` waits for: stepping (IMU, gated start) + smooth()
        "collect_s": t - t_collect,
        "smooth_s": t_end - t,
        "build_s": r.build_s,
        "optimize_s": r.optimize_s,
        "covariance_s": r.covariance_s,
        "lm_iterations": r.iterations,
        "lm_iterations_per_pass": list(r.iterations_per_pass),
        "ape_mean_m": evaluate_trajectory(r.trajectory, drive.ground_truth).ape_mean_m,
    }
    peer, peer_trajectory = plain_gtsam_lm(batch, inputs, n_batch)
    peer["ape_mean_m"] = evaluate_trajectory(peer_trajectory, drive.ground_truth).ape_mean_m
    result["plain_gtsam_lm"] = peer
    ratio_batch = result["batch"]["whole_s"] / peer["whole_s"]
    result["batch"]["whole_over_plain_gtsam_lm"] = ratio_batch
    result["batch"]["target_ratio"] = BATCH_TARGET_RATIO
    result["batch"]["pass"] = bool(ratio_batch <= BATCH_TARGET_RATIO)
    result["cpu"] = cpu_name()

    ekf = build("ekf")
    ekf_s, _ = drive_estimator(ekf, inputs, args.steps, "ekf")
    result["ekf"] = {"updates_per_s": float(len(ekf_s) / ekf_s.sum()), "step_p50_ms": float(np.median(ekf_s) * 1e3)}

    print(f"\n{'':<28}{'p50 [ms]':>10}{'mean [ms]':>10}{'p95 [ms]':>10}{'ratio p50':>11}{'ratio mean':>11}"
          f"{'ratio p95':>11}")  # fmt: skip
    for name in series:
        for at in (1000, late):
            r = res_isam2[f"{name}_at_{at}"]
            qs = ("p50", "mean", "p95") if at == late else ()
            ratios = "".join(f"{res_isam2[f'{name}_ratio_{q}']:>11.2f}" for q in qs)
            cells = "".join(f"{r[f'{q}_ms']:>10.3f}" for q in ("p50", "mean", "p95"))
            print(f"iSAM2 {f'{name}_at_{at}':<22}{cells}{ratios}")
    print(
        f"iSAM2 ratios (step {late} / 1000), CPU time, p50 and mean: max {max(cpu_ratios):.2f} -> "
        f"{'PASS' if res_isam2['bounded'] else 'FAIL'} (<= 1.5); wall time of the update: p50 {ratio:.2f}, "
        f"p95 {ratio95:.2f} (load average {result['load_average_1_5_15'][0]:.1f})"
    )
    b = result["batch"]
    print(
        f"batch, {b['poses']} poses: whole {b['whole_s']:.2f} s = stepping {b['collect_s']:.2f} s + smooth() "
        f"{b['smooth_s']:.2f} s (graphs {b['build_s']:.2f} s, LM {b['optimize_s']:.2f} s in {b['lm_iterations']} "
        f"iterations over {len(b['lm_iterations_per_pass'])} passes, marginals {b['covariance_s']:.2f} s)"
    )
    print(
        f"plain GTSAM LM (peer), same IMU and measurement factors, same start: whole {peer['whole_s']:.2f} s = "
        f"factors {peer['build_s']:.2f} s + LM {peer['optimize_s']:.2f} s in {peer['lm_iterations']} iterations"
    )
    print(
        f"batch / peer: {ratio_batch:.2f} -> {'PASS' if b['pass'] else 'FAIL'} (<= {BATCH_TARGET_RATIO}); mean APE "
        f"batch {b['ape_mean_m']:.4f} m, peer {peer['ape_mean_m']:.4f} m ({result['cpu']})"
    )
    print(f"EKF: {result['ekf']['updates_per_s']:.0f} updates/s")
    write_json_atomic(args.out, result)
    return 0 if res_isam2["bounded"] and b["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
