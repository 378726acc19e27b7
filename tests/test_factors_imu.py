"""IMU preintegration from config: zero-order hold over chunked samples, gravity, extrinsics, constraints."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors.config import ConstraintConfig, ImuPreintegrationConfig
from factors.constraints import attitude_prior, height_prior, nonholonomic_chord, nonholonomic_prior
from factors.imu import ImuBuffer, preintegration_params
from geoloc.geometry import make_T, rot_x, rot_z, rpy_to_R
from geoloc.sim.imu import simulate_imu
from geoloc.sim.motion import random_drive_motion
from geoloc.types import ImuSamples

G = 9.81


def constant_imu(t_s: np.ndarray, accel, gyro) -> ImuSamples:
    n = len(t_s)
    return ImuSamples(t_s, np.tile(accel, (n, 1)), np.tile(gyro, (n, 1)))


def predict(params, buf: ImuBuffer, t_s: float, pose=None, vel=None, consume=True):
    pim = gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias())
    buf.integrate_to(pim, t_s, consume=consume)
    nav = gtsam.NavState(pose or gtsam.Pose3(), np.zeros(3) if vel is None else vel)
    return pim, pim.predict(nav, gtsam.imuBias.ConstantBias())


@pytest.mark.parametrize("chunk", [1, 7, 1000])
def test_constant_acceleration_any_chunking(chunk):
    params = preintegration_params(ImuPreintegrationConfig(gravity_mps2=G))
    imu = constant_imu(np.arange(0.0, 2.0, 0.01), [1.0, 0.0, G], [0.0, 0.0, 0.0])
    buf = ImuBuffer(params, 0.0)
    for i in range(0, len(imu), chunk):
        buf.add(ImuSamples(imu.t_s[i : i + chunk], imu.accel_mps2[i : i + chunk], imu.gyro_radps[i : i + chunk]))
    pim, nav = predict(params, buf, 1.5)
    assert pim.deltaTij() == pytest.approx(1.5, abs=1e-12)
    np.testing.assert_allclose(nav.pose().translation(), [0.5 * 1.5**2, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(nav.velocity(), [1.5, 0.0, 0.0], atol=1e-9)
    # the rest of the buffer continues from the cursor
    pim2, nav2 = predict(params, buf, 1.99)
    assert pim2.deltaTij() == pytest.approx(0.49, abs=1e-12)


def test_interpolation_between_samples_and_hold_after():
    params = preintegration_params(ImuPreintegrationConfig(gravity_mps2=G))
    buf = ImuBuffer(params, 0.0)
    buf.add(ImuSamples(np.array([0.0, 1.0]), np.array([[2.0, 0, G], [0.0, 0, G]]), np.zeros((2, 3))))
    # 1 s at the midpoint value 1 m/s^2, then the last sample (0) held for 1 s
    _, nav = predict(params, buf, 2.0, consume=False)
    np.testing.assert_allclose(nav.velocity(), [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(nav.pose().translation(), [0.5 + 1.0, 0.0, 0.0], atol=1e-9)
    _, again = predict(params, buf, 2.0)  # consume=False left the buffer untouched
    np.testing.assert_allclose(again.pose().translation(), nav.pose().translation(), atol=1e-12)


def test_out_of_order_samples_are_an_error():
    buf = ImuBuffer(preintegration_params(ImuPreintegrationConfig()), 0.0)
    buf.add(constant_imu(np.array([0.0, 0.01]), [0, 0, G], [0, 0, 0]))
    with pytest.raises(ValueError, match="out of order"):
        buf.add(constant_imu(np.array([0.005]), [0, 0, G], [0, 0, 0]))


def test_gap_is_logged(caplog):
    params = preintegration_params(ImuPreintegrationConfig(max_gap_s=0.5))
    buf = ImuBuffer(params, 0.0)
    buf.add(constant_imu(np.array([0.0, 0.01, 1.2]), [0, 0, G], [0, 0, 0]))
    with caplog.at_level("WARNING"):
        predict(params, buf, 1.3)
    assert "IMU gap of 1.190 s" in caplog.text


def test_no_samples_is_an_error():
    buf = ImuBuffer(preintegration_params(ImuPreintegrationConfig()), 0.0)
    with pytest.raises(ValueError, match="no IMU sample"):
        predict(buf.params, buf, 1.0)


def test_preintegration_follows_simulated_drive_with_extrinsic():
    # a noise-free simulated IMU mounted upside down and sideways: the preintegrated body motion follows the truth
    # (lever arms: see docs/estimators.md)
    motion = random_drive_motion(seed=3, duration_s=20.0)
    T_body_imu = make_T(rot_z(np.deg2rad(90.0)) @ rot_x(np.deg2rad(180.0)), [0.0, 0.0, 0.0])
    imu = simulate_imu(motion, T_body_imu, None)
    params = preintegration_params(ImuPreintegrationConfig(gravity_mps2=G), T_body_imu)
    buf = ImuBuffer(params, motion.t_s[0])
    buf.add(imu)
    i0, i1 = 1000, 1500
    T0 = motion.T_world_body[i0]
    pim = gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias())
    buf.integrate_to(gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias()), motion.t_s[i0])
    buf.integrate_to(pim, motion.t_s[i1])
    nav = pim.predict(gtsam.NavState(gtsam.Pose3(T0), motion.velocity_world_mps[i0]), gtsam.imuBias.ConstantBias())
    err_m = np.linalg.norm(nav.pose().translation() - motion.position_world_m[i1])
    travelled_m = np.linalg.norm(motion.position_world_m[i1] - motion.position_world_m[i0])
    assert travelled_m > 10.0
    assert err_m < 0.01
    R_err = nav.pose().rotation().matrix().T @ motion.R_world_body[i1]
    assert np.degrees(np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1))) < 0.01


def _err(factor, key, value) -> np.ndarray:
    values = gtsam.Values()
    values.insert(key, value)
    return np.asarray(factor.unwhitenedError(values))


def test_weak_constraints():
    cfg = ConstraintConfig(z_sigma_m=5.0, roll_pitch_sigma_rad=0.1)
    k = gtsam.symbol("x", 1)
    h = height_prior(k, 2.0, cfg)
    np.testing.assert_allclose(_err(h, k, gtsam.Pose3(make_T(np.eye(3), [30.0, -4.0, 3.5]))), [30.0, -4.0, 1.5])
    a = attitude_prior(k, cfg)
    tilted = gtsam.Pose3(make_T(rpy_to_R(0.03, -0.04, 2.5), [1.0, 2.0, 3.0]))
    assert np.linalg.norm(_err(a, k, tilted)) == pytest.approx(np.hypot(0.03, 0.04), rel=1e-2)
    assert height_prior(k, 0.0, ConstraintConfig(z_sigma_m=0.0)) is None
    assert attitude_prior(k, ConstraintConfig(roll_pitch_sigma_rad=0.0)) is None


def test_nonholonomic_prior_penalises_only_sideways_and_vertical():
    cfg = ConstraintConfig(lateral_sigma_mps=0.1, vertical_sigma_mps=0.2)
    kv = gtsam.symbol("v", 1)
    R = rot_z(0.7)
    f = nonholonomic_prior(kv, R, cfg)
    values = gtsam.Values()
    values.insert(kv, R @ np.array([15.0, 0.0, 0.0]))
    assert 2 * f.error(values) < 1e-3  # forward motion is free
    values.update(kv, R @ np.array([15.0, 0.1, 0.2]))
    assert 2 * f.error(values) == pytest.approx(1.0 + 1.0, rel=1e-3)


def _chord_error(f, k0, k1, T0, T1) -> float:
    values = gtsam.Values()
    values.insert(k0, gtsam.Pose3(T0))
    values.insert(k1, gtsam.Pose3(T1))
    return 2 * f.error(values)


def _arc_pose(heading_rad: float, radius_m: float, arc_rad: float, start=(3.0, -2.0, 1.0)) -> np.ndarray:
    """The pose after driving ``arc_rad`` of a left circle of ``radius_m`` from ``start`` at ``heading_rad``."""
    p0 = np.asarray(start, float)
    chord = 2 * radius_m * np.sin(arc_rad / 2)
    d = heading_rad + arc_rad / 2  # the chord bisects the turn
    return make_T(rot_z(heading_rad + arc_rad), p0 + chord * np.array([np.cos(d), np.sin(d), 0.0]))


@pytest.mark.parametrize("heading_rad", [0.0, 1.1, -2.9])
def test_nonholonomic_chord_is_free_along_an_arc_whatever_the_world_heading(heading_rad):
    cfg = ConstraintConfig(lateral_sigma_mps=0.1, vertical_sigma_mps=0.2)
    k0, k1 = gtsam.symbol("x", 0), gtsam.symbol("x", 1)
    arc, radius, dt = 0.3, 25.0, 1.0
    T0 = make_T(rot_z(heading_rad), [3.0, -2.0, 1.0])
    T1 = _arc_pose(heading_rad, radius, arc)
    f = nonholonomic_chord(k0, k1, rot_z(arc), chord_m=5.0, dt_s=dt, cfg=cfg)  # a wrong chord: along is loose
    assert _chord_error(f, k0, k1, T0, T1) < 1e-3
    # 0.1 m sideways (the later pose's left) and 0.2 m up: one sigma each (sigma = velocity sigma x dt)
    off = T1.copy()
    left = rot_z(heading_rad + arc / 2)[:, 1]  # across the chord
    off[:3, 3] += 0.1 * left + np.array([0.0, 0.0, 0.2])
    assert _chord_error(f, k0, k1, T0, off) == pytest.approx(2.0, rel=2e-2)
    # a world rotation of both poses changes nothing (no world direction is frozen)
    W = make_T(rot_z(0.8), [10.0, 5.0, 0.0])
    assert _chord_error(f, k0, k1, W @ T0, W @ off) == pytest.approx(_chord_error(f, k0, k1, T0, off), rel=1e-6)


def test_nonholonomic_chord_sigma_scales_with_the_interval_by_default():
    cfg = ConstraintConfig(lateral_sigma_mps=0.1, vertical_sigma_mps=0.1)
    k0, k1 = gtsam.symbol("x", 0), gtsam.symbol("x", 1)
    T0 = np.eye(4)
    T1 = make_T(np.eye(3), [10.0, 0.05, 0.0])  # 5 cm sideways over a straight 10 m
    e_fast = _chord_error(nonholonomic_chord(k0, k1, np.eye(3), 10.0, 0.1, cfg), k0, k1, T0, T1)
    e_slow = _chord_error(nonholonomic_chord(k0, k1, np.eye(3), 10.0, 1.0, cfg), k0, k1, T0, T1)
    assert e_fast == pytest.approx((0.05 / 0.01) ** 2, rel=1e-2)
    assert e_slow == pytest.approx((0.05 / 0.1) ** 2, rel=1e-2)


def test_nonholonomic_chord_sigma_with_a_correlation_time_scales_with_the_root_of_the_interval():
    cfg = ConstraintConfig(lateral_sigma_mps=0.1, vertical_sigma_mps=0.1, correlation_s=0.5)
    k0, k1 = gtsam.symbol("x", 0), gtsam.symbol("x", 1)
    T0 = np.eye(4)
    T1 = make_T(np.eye(3), [10.0, 0.05, 0.0])  # 5 cm sideways over a straight 10 m
    e_fast = _chord_error(nonholonomic_chord(k0, k1, np.eye(3), 10.0, 0.1, cfg), k0, k1, T0, T1)
    e_slow = _chord_error(nonholonomic_chord(k0, k1, np.eye(3), 10.0, 1.0, cfg), k0, k1, T0, T1)
    assert e_slow == pytest.approx((0.05 / 0.1) ** 2, rel=1e-2)  # 1 s epochs: sigma 0.1 m/s x 1 s
    assert e_fast == pytest.approx((0.05 / (0.1 * np.sqrt(0.1))) ** 2, rel=1e-2)  # not 0.1 m/s x 0.1 s
    loose = ConstraintConfig(lateral_sigma_mps=0.1, vertical_sigma_mps=0.1, correlation_s=2.0)
    e_loose = _chord_error(nonholonomic_chord(k0, k1, np.eye(3), 10.0, 1.0, loose), k0, k1, T0, T1)
    assert e_loose == pytest.approx(e_slow / 4.0, rel=1e-2)


@pytest.mark.parametrize("axis", [1, 2])
def test_nonholonomic_chord_information_per_second_does_not_depend_on_the_epoch_rate(axis):
    """A steady sideways (or vertical) drift of 0.2 m/s for 1 s costs the same as one 1-s chord or ten 0.1-s ones."""
    cfg = ConstraintConfig(lateral_sigma_mps=0.1, vertical_sigma_mps=0.1, correlation_s=0.5)
    drift = np.zeros(3)
    drift[axis] = 0.2
    step = np.array([12.0, 0.0, 0.0]) + drift  # per second
    keys = [gtsam.symbol("x", i) for i in range(11)]

    def cost(n: int) -> float:
        dt = 1.0 / n
        total = 0.0
        for i in range(n):
            T0 = make_T(np.eye(3), step * i * dt)
            T1 = make_T(np.eye(3), step * (i + 1) * dt)
            f = nonholonomic_chord(keys[i], keys[i + 1], np.eye(3), 12.0 * dt, dt, cfg)
            total += _chord_error(f, keys[i], keys[i + 1], T0, T1)
        return total

    assert cost(1) == pytest.approx(0.2**2 / (0.1**2 * 2 * 0.5), rel=1e-3)
    assert cost(10) == pytest.approx(cost(1), rel=1e-3)
    cfg = ConstraintConfig(lateral_sigma_mps=0.1, vertical_sigma_mps=0.1)  # the default: per epoch
    assert cost(10) == pytest.approx(10 * cost(1), rel=1e-3)  # ten epochs a second count the drift ten times
