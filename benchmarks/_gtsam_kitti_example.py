"""GTSAM's own IMUKittiExampleGPS, run as a peer inside benchmarks/bench_kitti_gps.py.

A port of ``python/gtsam/examples/IMUKittiExampleGPS.py`` as shipped in the gtsam wheel (itself a port of
``examples/IMUKittiExampleGPS.cpp``). The data loaders and the IMU parameters are the wheel's own functions
(``loadKittiData``, ``getImuParams``: ``gtsam.findExampleDataFile`` on ``KittiEquivBiasedImu.txt``,
``KittiEquivBiasedImu_metadata.txt``, ``KittiGps_converted.txt``); the main loop (the example's ``optimize``)
is repeated here line for line, with these changes:

1. Factorization QR instead of CHOLESKY. On gtsam 4.3 the example as shipped stops at its first ``isam.update``
   (GPS epoch 22, after the 21 epochs it accumulates) with ``IndeterminantLinearSystemException`` near ``x21``:
   its pose priors give the rotation zero precision, so heading is observable only through the IMU factors
   and the GPS positions 10 and 20 epochs apart, and Cholesky of that nearly singular system fails. With QR the
   example runs through and gives the figures quoted before this benchmark ran it (held-out 0.77 m, all
   epochs 0.73 m). Nothing else in the solver is changed (``relinearizeSkip = 10``, default threshold).
1b. Only where that still fails, a rerun with ``relinearizeSkip = 1``. With a fix every 6th or 7th epoch (every
   5th, 8th, ..., 12th run through) the example's online estimate diverges (10^22 to 10^25 m by epoch 49 / 50) and QR's
   back-substitution meets non-finite values (``IndeterminantLinearSystemException`` near x49 / x50): iSAM2
   relinearizes only every 10th update, and the one Gauss-Newton step per update from the example's start
   (identity rotation, the heading 62 degrees off) does not recover in between. Relinearizing at every update
   runs through for every_n 5 to 12 (at every_n 10: 0.74 m held-out instead of 0.77 m, about twice the time
   per update). A run records whether it fell back and why (``PeerRun.fallback``); the failed attempt's time is
   in no figure (``PeerRun.failed_attempt_s``). Cholesky fails for every every_n from 5 to 12.
2. The prints (the example prints every new factor graph and pose) are dropped; they would dominate its time.
3. ``gps_skip`` is the benchmark's ``every_n`` (the example's is 10): GPS epoch i with ``i % every_n == 0`` is a
   pose prior, exactly the fixes ``geoloc.io.gtsam_kitti.gtsam_kitti_drive(every_n)`` keeps after the start
   (epoch 0 lies before the IMU stream; both start at epoch 1, ``first_gps_pose``). The first update waits for
   ``2 * every_n`` epochs, as the example's does.
4. Instrumentation: each step's ``isam.update`` and ``calculateEstimate`` (plus reading the current state) is
   timed with ``time.perf_counter`` (wall, the timer of geoloc's ``update_ms_median``) and
   ``time.process_time`` (CPU); the current estimate after each update is kept (the online trajectory).
5. ``max_duration_s``: an optional cut of the logs (for a fast test), GPS epochs up to that long after the
   first one.

Kept as in the wheel's Python example, which the previous constants came from: the bias random-walk sigma is
``sqrt(n) * sigma_per_sample`` with ``n`` the IMU samples integrated *since the start* (the Python port never
resets its counter). The C++ example resets it every interval (``n`` about 100); ``bias_count="interval"``
runs that variant, which is worse on these logs (1.34 m held-out at every 10th fix, against 0.77 m).

What is evaluated: the final ``isam.calculateEstimate()`` at every GPS epoch (what the example writes to its
CSV), with geoloc's metric code (``geoloc.metrics.evaluate_trajectory``) at the epochs the caller gives
(:func:`evaluate_peer`).
"""

from __future__ import annotations

import contextlib
import io
import time
from dataclasses import dataclass, field, replace

import numpy as np

__all__ = ["PeerRun", "load_example_data", "run_gtsam_kitti_example", "peer_trajectory", "evaluate_peer"]


@dataclass(frozen=True, eq=False)
class PeerRun:
    """What one run of the example produced.

    Attributes:
        t_s: GPS epochs of the states, ``first_gps_pose`` to the last, shape (N,).
        T_world_body: the final estimate (``isam.calculateEstimate()`` after the last update), shape (N, 4, 4).
        online_t_s: epochs at which an update ran, shape (U,) (the first ``2 * every_n`` epochs have none).
        online_T_world_body: the current state read right after each update, shape (U, 4, 4).
        used_t_s: the GPS epochs used as pose priors (besides the initial prior at ``first_gps_pose``), shape (M,).
        step_times_s: per update, wall time of ``isam.update`` + ``calculateEstimate`` + reading the state, (U,).
        step_cpu_times_s: the same in process CPU time, shape (U,).
        update_times_s: per update, wall time of ``isam.update`` alone, shape (U,).
        total_s: wall time of the whole loop (preintegration, factors, updates) and the final estimate.
        load_s: wall time of reading the logs.
        every_n, factorization, relinearize_skip, bias_count: the settings of the run that produced it.
        fallback: None, or why the run with the example's ``relinearizeSkip`` failed (then ``relinearize_skip``
            is the fallback's).
        failed_attempt_s: wall time of that failed attempt (0 without one).
    """

    t_s: np.ndarray
    T_world_body: np.ndarray
    online_t_s: np.ndarray
    online_T_world_body: np.ndarray
    used_t_s: np.ndarray
    step_times_s: np.ndarray
    step_cpu_times_s: np.ndarray
    update_times_s: np.ndarray
    total_s: float
    load_s: float
    every_n: int
    factorization: str
    relinearize_skip: int
    bias_count: str
    fallback: str | None = None
    failed_attempt_s: float = 0.0
    settings: dict = field(default_factory=dict)

    @property
    def n_updates(self) -> int:
        return len(self.step_times_s)


def load_example_data():
    """The example's inputs through the wheel's own loader: ``(calibration, imu_measurements, gps_measurements)``
    (its progress prints are swallowed)."""
    from gtsam.examples.IMUKittiExampleGPS import loadKittiData

    with contextlib.redirect_stdout(io.StringIO()):
        return loadKittiData()


def run_gtsam_kitti_example(
    every_n: int = 10,
    *,
    max_duration_s: float | None = None,
    factorization: str = "QR",
    relinearize_skip: int = 10,
    fallback_relinearize_skip: int | None = 1,
    bias_count: str = "cumulative",
    data=None,
) -> PeerRun:
    """Runs the example's iSAM2 loop (see the module docstring for what differs from the wheel's file).

    Args:
        every_n: GPS epoch i is a pose prior when ``i % every_n == 0`` (the example's ``gps_skip``).
        max_duration_s: use only the GPS epochs up to this long after the first state's; None for all.
        factorization: iSAM2's ("QR"; the example's "CHOLESKY" fails on gtsam 4.3).
        relinearize_skip: iSAM2's ``relinearizeSkip`` (the example's 10).
        fallback_relinearize_skip: when the run fails (a RuntimeError from gtsam, or a non-finite estimate), run
            again with this ``relinearizeSkip``; None: raise instead.
        bias_count: "cumulative" (the wheel's Python example) or "interval" (the C++ example).
        data: the output of :func:`load_example_data` (read when None).

    Raises:
        ValueError: bad settings, or a non-identity IMU-to-body transform (the example refuses it too).
        RuntimeError: the run failed (and so did the fallback, if any).
    """
    if int(every_n) != every_n or every_n < 1:
        raise ValueError(f"every_n={every_n!r}: must be an integer >= 1")
    if bias_count not in ("cumulative", "interval"):
        raise ValueError(f"bias_count={bias_count!r}: expected 'cumulative' or 'interval'")
    t_load = time.perf_counter()
    data = data if data is not None else load_example_data()
    load_s = time.perf_counter() - t_load
    kwargs = dict(max_duration_s=max_duration_s, factorization=factorization, bias_count=bias_count, data=data)
    t_try = time.perf_counter()
    try:
        run = _optimize(every_n, relinearize_skip=relinearize_skip, **kwargs)
    except (RuntimeError, FloatingPointError) as e:
        if fallback_relinearize_skip is None or fallback_relinearize_skip == relinearize_skip:
            raise
        failed_s = time.perf_counter() - t_try
        reason = " ".join(" ".join(str(e).strip().splitlines()[:2]).split())
        run = _optimize(every_n, relinearize_skip=fallback_relinearize_skip, **kwargs)
        run = replace(run, fallback=f"relinearizeSkip {relinearize_skip}: {reason}", failed_attempt_s=failed_s)
    return replace(run, load_s=load_s)


def _optimize(
    every_n: int,
    *,
    max_duration_s: float | None,
    factorization: str,
    relinearize_skip: int,
    bias_count: str,
    data,
) -> PeerRun:
    """One run of the example's loop; raises RuntimeError (gtsam's) or FloatingPointError (non-finite estimate)."""
    import gtsam
    from gtsam import Pose3, noiseModel
    from gtsam.examples.IMUKittiExampleGPS import getImuParams
    from gtsam.symbol_shorthand import B, V, X

    gps_skip = int(every_n)

    kitti_calibration, imu_measurements, gps_measurements = data
    if not kitti_calibration.bodyTimu.equals(Pose3(), 1e-8):
        raise ValueError("the example supports only an identity IMU-to-body transform")

    # the example's main(): configuration and noise models
    first_gps_pose = 1
    noise_model_gps = noiseModel.Diagonal.Precisions(np.asarray([0, 0, 0] + [1.0 / 0.07] * 3))
    sigma_init_x = noiseModel.Diagonal.Precisions(np.asarray([0, 0, 0, 1, 1, 1]))
    sigma_init_v = noiseModel.Diagonal.Sigmas(np.ones(3) * 1000.0)
    sigma_init_b = noiseModel.Diagonal.Sigmas(np.asarray([0.1] * 3 + [5.00e-05] * 3))

    n_gps = len(gps_measurements)
    if max_duration_s is not None:
        t_first = gps_measurements[first_gps_pose].time
        n_gps = sum(1 for g in gps_measurements if g.time <= t_first + max_duration_s)
    if n_gps < first_gps_pose + 2 * gps_skip + 2:
        raise ValueError(f"{n_gps} GPS epochs: too few for a first update after {2 * gps_skip} epochs")

    t_start = time.perf_counter()
    # the example's optimize()
    current_pose_global = Pose3(gtsam.Rot3(), gps_measurements[first_gps_pose].position)
    current_velocity_global = np.zeros(3)
    current_bias = gtsam.imuBias.ConstantBias()

    imu_params = getImuParams(kitti_calibration)

    isam_params = gtsam.ISAM2Params()
    isam_params.setFactorization(factorization)  # the example: "CHOLESKY" (fails on gtsam 4.3, see above)
    isam_params.relinearizeSkip = relinearize_skip  # the example: 10
    isam = gtsam.ISAM2(isam_params)

    new_factors = gtsam.NonlinearFactorGraph()
    new_values = gtsam.Values()

    j = 0
    included_imu_measurement_count = 0
    used_t, online_t, online_T = [], [], []
    step_wall, step_cpu, update_wall = [], [], []

    for i in range(first_gps_pose, n_gps):
        current_pose_key = X(i)
        current_vel_key = V(i)
        current_bias_key = B(i)
        t = gps_measurements[i].time

        if i == first_gps_pose:
            new_values.insert(current_pose_key, current_pose_global)
            new_values.insert(current_vel_key, current_velocity_global)
            new_values.insert(current_bias_key, current_bias)

            new_factors.addPriorPose3(current_pose_key, current_pose_global, sigma_init_x)
            new_factors.addPriorVector(current_vel_key, current_velocity_global, sigma_init_v)
            new_factors.addPriorConstantBias(current_bias_key, current_bias, sigma_init_b)
        else:
            t_previous = gps_measurements[i - 1].time

            current_summarized_measurement = gtsam.PreintegratedImuMeasurements(imu_params, current_bias)
            if bias_count == "interval":  # the C++ example declares the counter inside the loop
                included_imu_measurement_count = 0
            while j < len(imu_measurements) and imu_measurements[j].time <= t:
                if imu_measurements[j].time >= t_previous:
                    current_summarized_measurement.integrateMeasurement(
                        imu_measurements[j].accelerometer, imu_measurements[j].gyroscope, imu_measurements[j].dt
                    )
                    included_imu_measurement_count += 1
                j += 1

            previous_pose_key = X(i - 1)
            previous_vel_key = V(i - 1)
            previous_bias_key = B(i - 1)

            new_factors.push_back(
                gtsam.ImuFactor(
                    previous_pose_key,
                    previous_vel_key,
                    current_pose_key,
                    current_vel_key,
                    previous_bias_key,
                    current_summarized_measurement,
                )
            )

            sigma_between_b = gtsam.noiseModel.Diagonal.Sigmas(
                np.asarray(
                    [np.sqrt(included_imu_measurement_count) * kitti_calibration.accelerometer_bias_sigma] * 3
                    + [np.sqrt(included_imu_measurement_count) * kitti_calibration.gyroscope_bias_sigma] * 3
                )
            )
            new_factors.push_back(
                gtsam.BetweenFactorConstantBias(
                    previous_bias_key, current_bias_key, gtsam.imuBias.ConstantBias(), sigma_between_b
                )
            )

            gps_pose = Pose3(current_pose_global.rotation(), gps_measurements[i].position)
            if (i % gps_skip) == 0:
                new_factors.addPriorPose3(current_pose_key, gps_pose, noise_model_gps)
                new_values.insert(current_pose_key, gps_pose)
                used_t.append(t)
            else:
                new_values.insert(current_pose_key, current_pose_global)

            new_values.insert(current_vel_key, current_velocity_global)
            new_values.insert(current_bias_key, current_bias)

            # the example accumulates 2*gps_skip epochs before the first update, so that heading is observable
            if i > (first_gps_pose + 2 * gps_skip):
                w0, c0 = time.perf_counter(), time.process_time()
                isam.update(new_factors, new_values)
                w1 = time.perf_counter()

                new_factors.resize(0)
                new_values.clear()

                result = isam.calculateEstimate()
                current_pose_global = result.atPose3(current_pose_key)
                current_velocity_global = result.atVector(current_vel_key)
                current_bias = result.atConstantBias(current_bias_key)
                step_wall.append(time.perf_counter() - w0)
                step_cpu.append(time.process_time() - c0)
                update_wall.append(w1 - w0)
                online_t.append(t)
                online_T.append(current_pose_global.matrix())

    # the example's save_results(): the final estimate at every epoch
    result = isam.calculateEstimate()
    idx = range(first_gps_pose, n_gps)
    T_final = np.stack([result.atPose3(X(i)).matrix() for i in idx])
    total_s = time.perf_counter() - t_start
    if not np.all(np.isfinite(T_final)):
        raise FloatingPointError("the example's final estimate is not finite")
    return PeerRun(
        t_s=np.array([gps_measurements[i].time for i in idx]),
        T_world_body=T_final,
        online_t_s=np.array(online_t),
        online_T_world_body=np.stack(online_T),
        used_t_s=np.array(used_t),
        step_times_s=np.array(step_wall),
        step_cpu_times_s=np.array(step_cpu),
        update_times_s=np.array(update_wall),
        total_s=total_s,
        load_s=0.0,
        every_n=gps_skip,
        factorization=factorization,
        relinearize_skip=relinearize_skip,
        bias_count=bias_count,
        settings={"first_gps_pose": first_gps_pose, "gps_sigma_m": float(np.sqrt(0.07)), "n_gps_epochs": n_gps},
    )


def _trajectory(t_s: np.ndarray, T: np.ndarray, label: str):
    from geoloc.estimation.interface import Trajectory

    return Trajectory(np.asarray(t_s), np.asarray(T), np.zeros((len(t_s), 3, 3)), label)


def peer_trajectory(run: PeerRun, online: bool = False, label: str = "gtsam_example"):
    """The run's final (or online) estimate as a geoloc ``Trajectory`` (zero covariances: the example computes
    none), for ``geoloc.metrics.evaluate_trajectory``."""
    if online:
        return _trajectory(run.online_t_s, run.online_T_world_body, f"{label}_online")
    return _trajectory(run.t_s, run.T_world_body, label)


def evaluate_peer(
    run: PeerRun,
    ground_truth,
    held_out_t_s: np.ndarray,
    epochs_t_s: np.ndarray,
    metrics_cfg=None,
    skip_first_update: bool = True,
) -> dict:
    """The peer's figures with geoloc's metric code, JSON-ready.

    Args:
        run: the example's run.
        ground_truth: the drive's ground truth (``geoloc.types.PoseSeries``).
        held_out_t_s: the held-out epochs (geoloc's ``RunInputs.held_out_t_s``).
        epochs_t_s: all evaluation epochs (geoloc's ``RunInputs.epochs_t_s``).
        metrics_cfg: geoloc's ``MetricsConfig`` (None: defaults).
        skip_first_update: leave the first update out of the per-update statistics, as geoloc's iSAM2 figures
            do (the example's first update solves the 2 * every_n epochs it accumulated).

    Returns:
        ``held_out_rmse_m``, ``all_rmse_m``, ``update_ms_median``, ``update_ms_p95`` (per step: iSAM2 update and
        the estimate, wall), ``total_s``, ``n_updates`` and details (full metrics, CPU times, the online estimate).
    """
    from geoloc.metrics import evaluate_trajectory

    final = peer_trajectory(run)
    m_held = evaluate_trajectory(final, ground_truth, metrics_cfg, t_eval_s=held_out_t_s)
    m_all = evaluate_trajectory(final, ground_truth, metrics_cfg, t_eval_s=epochs_t_s)
    online = peer_trajectory(run, online=True)
    online_held = np.intersect1d(held_out_t_s, run.online_t_s)
    m_online = (
        evaluate_trajectory(online, ground_truth, metrics_cfg, t_eval_s=online_held) if len(online_held) else None
    )
    k = 1 if skip_first_update and run.n_updates > 1 else 0

    def ms(x: np.ndarray, q: float) -> float:
        return float(np.percentile(x[k:], q) * 1e3)

    return {
        "held_out_rmse_m": m_held.ape_rmse_m,
        "all_rmse_m": m_all.ape_rmse_m,
        "update_ms_median": ms(run.step_times_s, 50),
        "update_ms_p95": ms(run.step_times_s, 95),
        "total_s": run.total_s,
        "n_updates": run.n_updates,
        "timed": "per update: isam.update + calculateEstimate + reading the state, time.perf_counter; "
        + ("the first update left out of median/p95" if k else "every update"),
        "update_cpu_ms_median": ms(run.step_cpu_times_s, 50),
        "update_cpu_ms_p95": ms(run.step_cpu_times_s, 95),
        "isam2_update_only_ms_median": ms(run.update_times_s, 50),
        "load_s": run.load_s,
        "n_used_fixes": len(run.used_t_s),
        "every_n": run.every_n,
        "factorization": run.factorization,
        "relinearize_skip": run.relinearize_skip,
        "fallback": run.fallback,
        "failed_attempt_s": run.failed_attempt_s,
        "bias_count": run.bias_count,
        "held_out": m_held.to_dict(),
        "all": m_all.to_dict(),
        "online_held_out_after_first_update": None if m_online is None else m_online.to_dict(),
        **run.settings,
    }
