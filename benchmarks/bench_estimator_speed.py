"""Estimator speed on a long synthetic drive (10 Hz measurements, 100 Hz IMU).

- iSAM2 (fixed lag, configs/estimators/isam2.yaml): the time of each smoother update and of the whole ``step``
  (preintegration, factors, updates, estimate and marginal covariances), p50, mean and p95 over the 1,000 steps
  around step 10,000, run by smoothers with different histories behind them: the one started at the drive's start
  (10,000 steps in) and three started later (2,000, 5,000 and 8,000 steps in at the window), each from the ground
  truth there. Target (bounded cost): the full smoother's p50 and mean within 1.5 times of the later ones' (their
  mean), so the same stretch of road costs no more after 10,000 steps than after 2,000-8,000. One late start is
  not enough: the cost of a window follows the smoother's state as well as the road (on the drive of seed 41 the
  smoothers 2,000 / 5,000 / 8,000 steps in took 0.86x / 0.66x / 1.02x the full one's updates at p50), and a
  smoother's first 1,500 steps or so cost less than the rest (seed 31: 0.74x at its steps 500-1,500). The
  windows are timed in turn, 100 steps at a time: the machine's own speed drifts (up to 2x within an hour on the
  shared machines, by half within a minute), and that way all see the same drift. The p95 is reported, not
  checked: iSAM2 relinearizes at every 10th update, so a window's p95 is the tail of the relinearizing updates.
  Wall time and the process's CPU time are both recorded; the verdict is on CPU time (other jobs on the shared
  2-core machine preempt the benchmark and inflate wall times at random). The load average is recorded.
- Batch (configs/estimators/batch.yaml): the whole work of smoothing 10,001 poses (stepping: IMU preintegration and
  the gated EKF that gives the start; then the graphs, LM and the marginal covariances), against the peer built
  here in the same run: plain GTSAM Levenberg-Marquardt on the same IMU and measurement factors from the same start
  (batch's initial values, handed over untimed), the IMU preintegrated sample by sample as GTSAM's examples do.
  Target (issue 23): batch's whole work at most 2x the peer's (its factors built and LM), and at most 20 s (the
  issue's figure for the slow machine). Batch and the peer run in turn, twice each, and each is timed by its
  faster run (the machine's drift again). Both solutions are compared with the ground truth (mean APE).
- EKF (configs/estimators/ekf.yaml): updates (``step`` with a measurement) per second.

    python benchmarks/bench_estimator_speed.py [--out ...] [--steps 10500] [--seed 5]

Exits 1 when iSAM2's cost is not bounded or batch misses the 2x target.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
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
HISTORIES = (2000, 5000, 8000)  # steps behind the late window of the smoothers started later
BATCH_TARGET_RATIO = 2.0  # batch's whole work over the plain-GTSAM peer's, at most
BATCH_TARGET_S = 20.0  # batch's whole work on 10,001 poses, at most (issue 23, on the slow machine)
BLOCK = 100  # iSAM2 steps of one window timed before the other window's next block
REPEATS = 2  # runs of batch and of the peer, in turn; each timed by its fastest


def drive_estimator(est, inputs, n_steps: int, desc: str) -> tuple[np.ndarray, np.ndarray]:
    """Steps ``est`` through the first ``n_steps`` measurements with the epoch driver (the IMU handed over before
    each timed step); returns the wall and the CPU time of each step, seconds, shapes (n_steps,)."""
    step = Stepper(est, inputs)
    wall, cpu = np.zeros(n_steps), np.zeros(n_steps)
    for i in tqdm(range(n_steps), desc=desc, unit="step", leave=False):
        wall[i], cpu[i], _, _ = step(i)
    return wall, cpu


class Stepper:
    """One estimator driven epoch by epoch through ``inputs``' measurements (the IMU handed over before each timed
    step). Calling it with the next index steps once and returns (wall s, CPU s) of the step and of the smoother
    updates in it (zeros for an estimator without ``update_times_s``)."""

    def __init__(self, est, inputs):
        self.est, self.inputs = est, inputs
        self.driver = EpochDriver(est, inputs.initial, inputs.t0_s)
        self.driver.push_imu(inputs.imu)
        self.next = 0

    def __call__(self, i: int) -> tuple[float, float, float, float]:
        assert i == self.next, (i, self.next)
        self.next += 1
        m = self.inputs.measurements[i]
        self.driver.feed_imu(m.t_s)
        n_upd = len(getattr(self.est, "update_times_s", ()))
        t, c = time.perf_counter(), time.process_time()
        self.driver.step(m.t_s, m)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        upd = getattr(self.est, "update_times_s", [])[n_upd:]
        upd_cpu = getattr(self.est, "update_cpu_times_s", [])[n_upd:]
        return wall, cpu, float(sum(upd)), float(sum(upd_cpu))


def restarted(inputs, i0: int):
    """The same drive from measurement ``i0`` on, started at the epoch before it from the ground truth there (the
    pose with the start's covariance, the velocity as the start has it), as ``prepare_inputs`` starts a drive."""
    t0 = inputs.measurements[i0 - 1].t_s
    gt = inputs.ground_truth
    j = int(np.argmin(np.abs(gt.t_s - t0)))
    assert abs(gt.t_s[j] - t0) < 1e-6, "measurements at ground-truth epochs"
    vel = None
    if inputs.initial.velocity_world_mps is not None:
        vel = (gt.T_world_body[j + 1, :3, 3] - gt.T_world_body[j, :3, 3]) / (gt.t_s[j + 1] - gt.t_s[j])
    initial = replace(inputs.initial, T_world_body=gt.T_world_body[j], velocity_world_mps=vel)
    i_imu = max(int(np.searchsorted(inputs.imu.t_s, t0, side="right")) - 1, 0)  # from the sample held at t0
    imu = inputs.imu.rows(i_imu, len(inputs.imu))
    return replace(inputs, imu=imu, measurements=inputs.measurements[i0:], initial=initial, t0_s=t0)


def isam2_windows(inputs, late: int) -> tuple[dict[int, dict[str, np.ndarray]], object]:
    """iSAM2's cost over the same stretch of the drive (``WINDOW`` steps each side of step ``late``) by smoothers
    with ``late`` and each of ``HISTORIES`` steps behind them (the later ones :func:`restarted` there), timed in
    turn, ``BLOCK`` steps at a time, so that all see the machine's drift.

    Returns:
        ({history: {"step" | "step_cpu" | "update" | "update_cpu": seconds per step, (2 WINDOW,)}}, the smoother
        started at the drive's start).
    """
    steppers = {late: Stepper(build("isam2"), inputs)}
    steppers.update({h: Stepper(build("isam2"), restarted(inputs, late - h)) for h in HISTORIES})
    for h, stepper in steppers.items():
        for i in tqdm(range(h - WINDOW), desc=f"iSAM2 ({h} steps in)", unit="step", leave=False):
            stepper(i)
    names = ("step", "step_cpu", "update", "update_cpu")
    out = {h: {n: np.zeros(2 * WINDOW) for n in names} for h in steppers}
    for b in tqdm(range(0, 2 * WINDOW, BLOCK), desc="iSAM2 (the windows, in turn)", unit="block", leave=False):
        for h, stepper in steppers.items():
            for j in range(b, min(b + BLOCK, 2 * WINDOW)):
                for n, v in zip(names, stepper(h - WINDOW + j), strict=True):
                    out[h][n][j] = v
    return out, steppers[late].est


def timed_batch(inputs, n_epochs: int) -> tuple[dict, object]:
    """Batch smoothing of ``n_epochs`` epochs as ``geoloc smooth`` runs it: stepping, then ``smooth()``."""
    batch = build("batch")
    t_collect = time.perf_counter()
    drive_estimator(batch, inputs, n_epochs, "batch (collect)")
    t = time.perf_counter()
    r = batch.smooth()
    t_end = time.perf_counter()
    timing = {
        "whole_s": t_end - t_collect,  # what `geoloc smooth` waits for: stepping (IMU, gated start) + smooth()
        "collect_s": t - t_collect,
        "smooth_s": t_end - t,
        "build_s": r.build_s,
        "optimize_s": r.optimize_s,
        "covariance_s": r.covariance_s,
        "lm_iterations": r.iterations,
        "lm_iterations_per_pass": list(r.iterations_per_pass),
    }
    return timing, batch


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


def percentiles_ms(x: np.ndarray) -> dict:
    return {"p50_ms": float(np.median(x) * 1e3), "mean_ms": float(np.mean(x) * 1e3),
            "p95_ms": float(np.percentile(x, 95) * 1e3), "n": len(x)}  # fmt: skip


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

    windows, isam2 = isam2_windows(inputs, late)
    res_isam2: dict = {"lag_s": isam2.cfg.isam2.lag_s, "fallbacks": len(isam2.fallbacks), "timed": "in turn"}
    res_isam2["histories"] = [*HISTORIES, late]
    for name in windows[late]:
        full = percentiles_ms(windows[late][name])
        res_isam2[f"{name}_full"] = full
        for h in HISTORIES:
            res_isam2[f"{name}_after_{h}"] = percentiles_ms(windows[h][name])
        for q in ("p50", "mean", "p95"):
            later = np.mean([res_isam2[f"{name}_after_{h}"][f"{q}_ms"] for h in HISTORIES])
            res_isam2[f"{name}_ratio_{q}"] = full[f"{q}_ms"] / later
    ratio, ratio95 = res_isam2["update_ratio_p50"], res_isam2["update_ratio_p95"]
    cpu_ratios = [res_isam2[f"{n}_ratio_{p}"] for n in ("update_cpu", "step_cpu") for p in ("p50", "mean")]
    res_isam2["bounded"] = bool(max(cpu_ratios) <= 1.5)
    res_isam2["bounded_wall"] = bool(max(ratio, ratio95) <= 1.5)
    result["isam2"] = res_isam2
    result["load_average_1_5_15"] = list(os.getloadavg())

    n_batch = min(args.batch_poses, len(inputs.measurements))
    runs, peers = [], []
    for _ in range(REPEATS):  # in turn: both see the machine's drift
        timing, batch = timed_batch(inputs, n_batch)
        peer, peer_trajectory = plain_gtsam_lm(batch, inputs, n_batch)
        runs.append(timing)
        peers.append(peer)
    result["batch"] = min(runs, key=lambda r: r["whole_s"])
    result["batch"]["poses"] = n_batch + 1
    result["batch"]["whole_s_runs"] = [r["whole_s"] for r in runs]
    result["batch"]["ape_mean_m"] = evaluate_trajectory(batch.final_trajectory(), drive.ground_truth).ape_mean_m
    peer = min(peers, key=lambda r: r["whole_s"])
    peer["whole_s_runs"] = [r["whole_s"] for r in peers]
    peer["ape_mean_m"] = evaluate_trajectory(peer_trajectory, drive.ground_truth).ape_mean_m
    result["plain_gtsam_lm"] = peer
    ratio_batch = result["batch"]["whole_s"] / peer["whole_s"]
    result["batch"]["whole_over_plain_gtsam_lm"] = ratio_batch
    result["batch"]["target_ratio"] = BATCH_TARGET_RATIO
    result["batch"]["target_s"] = BATCH_TARGET_S
    result["batch"]["pass"] = bool(ratio_batch <= BATCH_TARGET_RATIO and result["batch"]["whole_s"] <= BATCH_TARGET_S)
    result["cpu"] = cpu_name()

    ekf = build("ekf")
    ekf_s, _ = drive_estimator(ekf, inputs, args.steps, "ekf")
    result["ekf"] = {"updates_per_s": float(len(ekf_s) / ekf_s.sum()), "step_p50_ms": float(np.median(ekf_s) * 1e3)}

    print(f"\n{'':<28}{'p50 [ms]':>10}{'mean [ms]':>10}{'p95 [ms]':>10}{'ratio p50':>11}{'ratio mean':>11}"
          f"{'ratio p95':>11}")  # fmt: skip
    for name in windows[late]:
        for key in [f"{name}_after_{h}" for h in HISTORIES] + [f"{name}_full"]:
            r = res_isam2[key]
            qs = ("p50", "mean", "p95") if key.endswith("full") else ()
            ratios = "".join(f"{res_isam2[f'{name}_ratio_{q}']:>11.2f}" for q in qs)
            cells = "".join(f"{r[f'{q}_ms']:>10.3f}" for q in ("p50", "mean", "p95"))
            print(f"iSAM2 {key:<22}{cells}{ratios}")
    print(
        f"iSAM2, steps {late - WINDOW}-{late + WINDOW}: the full smoother over those {list(HISTORIES)} steps in, "
        f"CPU time, p50 and mean: max {max(cpu_ratios):.2f} -> {'PASS' if res_isam2['bounded'] else 'FAIL'} "
        f"(<= 1.5); wall time of the update: p50 {ratio:.2f}, p95 {ratio95:.2f} (load average "
        f"{result['load_average_1_5_15'][0]:.1f})"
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
        f"batch / peer: {ratio_batch:.2f} -> {'PASS' if b['pass'] else 'FAIL'} (<= {BATCH_TARGET_RATIO}, and "
        f"<= {BATCH_TARGET_S:.0f} s); fastest of {REPEATS} runs each, in turn; mean APE "
        f"batch {b['ape_mean_m']:.4f} m, peer {peer['ape_mean_m']:.4f} m ({result['cpu']})"
    )
    print(f"EKF: {result['ekf']['updates_per_s']:.0f} updates/s")
    write_json_atomic(args.out, result)
    return 0 if res_isam2["bounded"] and b["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
