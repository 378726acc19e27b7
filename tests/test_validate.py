import logging
import math

import numpy as np
import pytest

from geoloc.estimation.ekf import EkfEstimator
from geoloc.estimation.interface import InitialState, run_estimator
from geoloc.estimation.validate import (
    InputError,
    ValidationConfig,
    find_gaps,
    imu_from_arrays,
    validate_inputs,
)
from geoloc.sim.imu import simulate_imu
from geoloc.sim.measurements import simulate_pose_measurements
from geoloc.sim.motion import random_drive_motion
from geoloc.types import ImuSamples


@pytest.fixture(scope="module")
def data():
    motion = random_drive_motion(9, 40.0)
    imu = simulate_imu(motion)
    meas = simulate_pose_measurements(motion, 10.0, 0.5, math.radians(0.5), np.random.default_rng(0))
    return motion, imu, meas


def test_clean_inputs_pass_unchanged(data):
    _, imu, meas = data
    v = validate_inputs(imu, meas)
    assert v.measurements == tuple(meas) and v.warnings == () and v.imu_gaps_s == ()
    np.testing.assert_array_equal(v.imu.t_s, imu.t_s)


def test_unsorted_and_duplicate_timestamps_name_source_and_index(data):
    _, imu, meas = data
    t = imu.t_s.copy()
    t[[100, 101]] = t[[101, 100]]
    with pytest.raises(InputError, match=r"imu\.csv: IMU sample timestamps not sorted: IMU sample 101"):
        imu_from_arrays(t, imu.accel_mps2, imu.gyro_radps, "imu.csv")
    t = imu.t_s.copy()
    t[51] = t[50]
    with pytest.raises(InputError, match="IMU sample 51 repeats"):
        imu_from_arrays(t, imu.accel_mps2, imu.gyro_radps, "imu.csv")
    swapped = list(meas)
    swapped[3], swapped[4] = swapped[4], swapped[3]
    with pytest.raises(InputError, match=r"drive7 \(measurements\): measurement timestamps not sorted: measurement 4"):
        validate_inputs(imu, swapped, source="drive7")
    with pytest.raises(InputError, match="repeats"):
        validate_inputs(imu, [meas[0], meas[0]])


def test_nan_rows_are_errors(data):
    _, imu, _ = data
    acc = imu.accel_mps2.copy()
    acc[[7, 9]] = np.nan
    with pytest.raises(InputError, match=r"imu\.csv: 2 IMU row\(s\) with NaN/inf, first at row 7 .*accel"):
        imu_from_arrays(imu.t_s, acc, imu.gyro_radps, "imu.csv")
    bad = ImuSamples(imu.t_s, imu.accel_mps2, np.where(np.arange(len(imu))[:, None] == 3, np.inf, imu.gyro_radps))
    with pytest.raises(InputError, match="row 3 .*gyro"):
        validate_inputs(bad, [])
    with pytest.raises(InputError, match="at least 2"):
        validate_inputs(imu.slice_time(0.0, 0.005), [])


def test_imu_gaps_warn_and_are_bridged_or_refused(data, caplog):
    motion, imu, meas = data
    keep = (imu.t_s < 20.0) | (imu.t_s > 21.5)
    gappy = ImuSamples(imu.t_s[keep], imu.accel_mps2[keep], imu.gyro_radps[keep])
    with caplog.at_level(logging.WARNING, logger="geoloc.estimation.validate"):
        v = validate_inputs(gappy, meas, source="drive")
    assert len(v.imu_gaps_s) == 1 and v.imu_gaps_s[0][0] < 20.0 < 21.5 < v.imu_gaps_s[0][1]
    assert "1 IMU gap(s) over 0.5 s" in caplog.text and "bridges" in v.warnings[0]
    assert len(v.measurements) == len(meas)  # measurements inside the gap are kept
    with pytest.raises(InputError, match="IMU gap"):
        validate_inputs(gappy, meas, ValidationConfig(imu_gap_policy="error"))
    # the documented bridging: the EKF runs through the gap
    init = InitialState(motion.T_world_body[0], np.eye(3) * 0.01, motion.velocity_world_mps[0], 0.1)
    ekf = EkfEstimator()
    causal, _ = run_estimator(ekf, v.imu, v.measurements, init, 0.0)
    assert ekf.stats["gaps"] == 1 and len(causal) == len(meas)
    assert find_gaps(gappy.t_s, 2.0) == ()


def test_measurements_outside_the_imu_span_are_dropped(data, caplog):
    _, imu, meas = data
    short = imu.slice_time(5.0, 30.0)
    with caplog.at_level(logging.WARNING, logger="geoloc.estimation.validate"):
        v = validate_inputs(short, meas)
    n_before = sum(m.t_s < short.t_s[0] for m in meas)
    n_after = sum(m.t_s > short.t_s[-1] for m in meas)
    assert (v.dropped_before, v.dropped_after) == (n_before, n_after) and n_before > 0 and n_after > 0
    assert len(v.measurements) == len(meas) - n_before - n_after
    assert f"dropped {n_before + n_after} of {len(meas)} measurement(s)" in caplog.text
