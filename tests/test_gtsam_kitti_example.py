"""The port of GTSAM's IMUKittiExampleGPS (benchmarks/_gtsam_kitti_example.py), the peer of
benchmarks/bench_kitti_gps.py: it sees the same fixes as geoloc, runs, and is accurate where the example is."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from geoloc.experiment import prepare_inputs  # noqa: E402
from geoloc.io.gtsam_kitti import gtsam_kitti_drive  # noqa: E402
from geoloc.metrics import evaluate_trajectory  # noqa: E402

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "_gtsam_kitti_example.py"


def _load_port():
    spec = importlib.util.spec_from_file_location("_gtsam_kitti_example", _PATH)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)
    spec.loader.exec_module(module)
    return module


port = _load_port()

#: the slice of the fast test: the first 60 s after the first state, every 10th GPS epoch a fix
SLICE_S = 60.0
EVERY_N = 10
#: measured on the slice: held-out RMSE 1.81 m (max 4.9 m), fixes at most 0.41 m off; linear interpolation
#: between the fixes (no IMU) gets 6.4 m held-out RMSE
SLICE_HELD_OUT_RMSE_BOUND_M = 3.0
SLICE_FIX_ERROR_BOUND_M = 1.0


@pytest.fixture(scope="module")
def data():
    return port.load_example_data()


def _inputs(every_n: int):
    return prepare_inputs(gtsam_kitti_drive(every_n=every_n))


@pytest.fixture(scope="module")
def inputs10():
    return _inputs(EVERY_N)


def _traj(run):
    return port.peer_trajectory(run)


def test_slice_runs_and_tracks(data, inputs10):
    run = port.run_gtsam_kitti_example(EVERY_N, max_duration_s=SLICE_S, data=data)
    assert run.fallback is None and run.relinearize_skip == 10 and run.factorization == "QR"
    # states at GPS epochs 1..60 (61 is 60.0004 s after 1), a fix at 10, 20, ..., 60: geoloc's fixes on the slice
    t_end = run.t_s[-1]
    assert len(run.t_s) == 60 and t_end - run.t_s[0] <= SLICE_S
    geoloc_fixes = np.array([m.t_s for m in inputs10.measurements if m.t_s <= t_end])
    np.testing.assert_array_equal(run.used_t_s, geoloc_fixes)
    assert len(run.used_t_s) == 6
    # updates from epoch 22 on (the example accumulates 2 * every_n epochs first), each timed
    assert run.n_updates == 60 - 21 == len(run.online_t_s) == len(run.update_times_s)
    assert np.all(run.step_times_s > 0) and np.all(run.step_times_s >= run.update_times_s)
    assert np.all(np.isfinite(run.T_world_body)) and np.all(np.isfinite(run.online_T_world_body))
    R = run.T_world_body[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)

    at_fixes = evaluate_trajectory(_traj(run), inputs10.ground_truth, t_eval_s=run.used_t_s)
    assert at_fixes.n_epochs == 6 and at_fixes.ape_max_m < SLICE_FIX_ERROR_BOUND_M
    held = inputs10.held_out_t_s[inputs10.held_out_t_s <= t_end]
    figures = port.evaluate_peer(run, inputs10.ground_truth, held, inputs10.epochs_t_s)
    assert figures["held_out"]["n_epochs"] == len(held) == 59 - 6  # epochs 2..60 less the fixes
    assert figures["held_out_rmse_m"] < SLICE_HELD_OUT_RMSE_BOUND_M
    for key in ("held_out_rmse_m", "all_rmse_m", "update_ms_median", "update_ms_p95", "total_s"):
        assert np.isfinite(figures[key]) and figures[key] > 0, key
    assert figures["n_updates"] == run.n_updates
    assert figures["update_ms_median"] <= figures["update_ms_p95"]


def test_imu_factors_carry_the_held_out_epochs(data, inputs10):
    """Dropping the IMU (all samples zero but gravity) must break the held-out accuracy: the bound is not loose
    enough to pass a port that ignores the IMU."""
    calibration, imu, gps = data
    flat = [type(m)(m.time, m.dt, np.array([0.0, 0.0, 9.8]), np.zeros(3)) for m in imu]
    run = port.run_gtsam_kitti_example(
        EVERY_N, max_duration_s=SLICE_S, data=(calibration, flat, gps), fallback_relinearize_skip=None
    )
    held = inputs10.held_out_t_s[inputs10.held_out_t_s <= run.t_s[-1]]
    m = evaluate_trajectory(_traj(run), inputs10.ground_truth, t_eval_s=held)
    assert m.ape_rmse_m > 2 * SLICE_HELD_OUT_RMSE_BOUND_M


def test_bad_settings_refused(data):
    with pytest.raises(ValueError, match="every_n"):
        port.run_gtsam_kitti_example(0, data=data)
    with pytest.raises(ValueError, match="bias_count"):
        port.run_gtsam_kitti_example(10, bias_count="per-step", data=data)
    with pytest.raises(ValueError, match="too few"):
        port.run_gtsam_kitti_example(10, max_duration_s=15.0, data=data)


@pytest.mark.slow
def test_full_logs_reproduce_the_example(data, inputs10):
    """The whole logs at every 10th fix: the example's own figures with QR (0.769 m held-out, 0.732 m all)."""
    run = port.run_gtsam_kitti_example(EVERY_N, data=data)
    assert run.fallback is None and run.n_updates == 469 - 21
    np.testing.assert_array_equal(run.used_t_s, [m.t_s for m in inputs10.measurements])
    f = port.evaluate_peer(run, inputs10.ground_truth, inputs10.held_out_t_s, inputs10.epochs_t_s)
    assert f["held_out"]["n_epochs"] == len(inputs10.held_out_t_s) == 422
    assert f["all"]["n_epochs"] == len(inputs10.epochs_t_s) == 468
    assert f["held_out_rmse_m"] == pytest.approx(0.769, abs=0.02)
    assert f["all_rmse_m"] == pytest.approx(0.732, abs=0.02)


@pytest.mark.slow
def test_every_7_falls_back_to_relinearizing_every_update(data):
    """With a fix every 7th epoch the example as shipped diverges; the port reruns with relinearizeSkip 1."""
    with pytest.raises(RuntimeError):
        port.run_gtsam_kitti_example(7, max_duration_s=60.0, fallback_relinearize_skip=None, data=data)
    run = port.run_gtsam_kitti_example(7, max_duration_s=60.0, data=data)
    assert run.fallback is not None and run.relinearize_skip == 1 and run.failed_attempt_s > 0
    assert np.all(np.isfinite(run.T_world_body))
    inputs = _inputs(7)
    held = inputs.held_out_t_s[inputs.held_out_t_s <= run.t_s[-1]]
    m = evaluate_trajectory(_traj(run), inputs.ground_truth, t_eval_s=held)
    assert m.ape_rmse_m < SLICE_HELD_OUT_RMSE_BOUND_M
