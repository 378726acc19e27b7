import numpy as np
import pytest

from geoloc.sim.motion import (
    SpeedProfileConfig,
    VehicleMotion,
    motion_along_path,
    random_drive_motion,
    random_path,
)


@pytest.fixture(scope="module")
def drive() -> VehicleMotion:
    return random_drive_motion(7, 240.0)


def _central(m: VehicleMotion, t: np.ndarray, d: float = 1e-4):
    return m.at(t - d), m.at(t), m.at(t + d), d


def test_derivatives_are_exact(drive):
    t = np.sort(np.random.default_rng(0).uniform(1.0, 239.0, 500))
    a, b, c, d = _central(drive, t)
    vel = (c.position_world_m - a.position_world_m) / (2 * d)
    acc = (c.velocity_world_mps - a.velocity_world_mps) / (2 * d)
    assert np.max(np.abs(vel - b.velocity_world_mps)) < 1e-5
    assert np.max(np.abs(acc - b.accel_world_mps2)) < 1e-4
    W = np.einsum("nji,njk->nik", b.R_world_body, (c.R_world_body - a.R_world_body) / (2 * d))
    omega = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
    assert np.max(np.abs(omega - b.angular_velocity_body_radps)) < 1e-5


def test_speed_and_acceleration_limits(drive):
    cfg = SpeedProfileConfig()
    v = drive.speed_mps
    assert v.max() <= cfg.max_speed_mps + 1e-9
    assert v.max() > 8.0  # it really drives
    assert v[0] < 0.01  # starts at rest
    vel, acc = drive.velocity_world_mps[:, :2], drive.accel_world_mps2[:, :2]
    a_lat = (vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0]) / np.maximum(v, 1e-6)
    a_long = np.sum(vel * acc, axis=1) / np.maximum(v, 1e-6)
    moving = v > 0.5
    assert np.max(np.abs(a_lat[moving])) < cfg.max_lateral_accel_mps2 * 1.1
    assert np.max(a_long[moving]) < cfg.max_accel_mps2 * 1.1
    assert np.min(a_long[moving]) > -cfg.max_decel_mps2 * 1.1
    assert np.max(np.abs(a_lat)) > 0.5  # it really turns


def test_suspension_model_signs(drive):
    cfg = SpeedProfileConfig()
    v = drive.speed_mps
    vel, acc = drive.velocity_world_mps[:, :2], drive.accel_world_mps2[:, :2]
    a_lat = (vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0]) / np.maximum(v, 1e-6)
    a_long = np.sum(vel * acc, axis=1) / np.maximum(v, 1e-6)
    moving = v > 1.0
    roll, pitch = drive.rpy_rad[moving, 0], drive.rpy_rad[moving, 1]
    np.testing.assert_allclose(roll, cfg.roll_per_accel_rad_per_mps2 * a_lat[moving], atol=1e-6)
    np.testing.assert_allclose(pitch, -cfg.pitch_per_accel_rad_per_mps2 * a_long[moving], atol=1e-6)
    # heading follows the velocity (no side slip)
    yaw = drive.rpy_rad[moving, 2]
    np.testing.assert_allclose(np.cos(yaw) * vel[moving, 1] - np.sin(yaw) * vel[moving, 0], 0.0, atol=1e-9)


def test_follows_the_path_with_stops_and_ends_at_rest():
    rng = np.random.default_rng(3)
    path = np.array([[0.0, 0.0], [200.0, 0.0], [200.0, 150.0], [50.0, 150.0]])
    cfg = SpeedProfileConfig(stop_spacing_m=0.0)
    m = motion_along_path(path, cfg, rng, rate_hz=50.0, stops_m=[100.0])
    assert m.t_s[1] - m.t_s[0] == pytest.approx(0.02)
    assert m.speed_mps[-1] < 0.01
    end_xy = m.position_world_m[-1, :2]
    assert np.linalg.norm(end_xy - path[-1]) < 1.0
    # distance of every position to the polyline: small (corners are rounded by the smoothing)
    p = m.position_world_m[:, :2]
    d = np.full(len(p), np.inf)
    for a, b in zip(path[:-1], path[1:], strict=True):
        u = np.clip(((p - a) @ (b - a)) / np.dot(b - a, b - a), 0, 1)
        d = np.minimum(d, np.linalg.norm(p - (a + u[:, None] * (b - a)), axis=1))
    assert d.max() < 3.0
    # the stop: standing still for the dwell near 100 m along the path
    still = m.speed_mps < 0.05
    x_still = p[still & (p[:, 0] > 50) & (p[:, 0] < 150) & (p[:, 1] < 1), 0]
    assert len(x_still) > cfg.stop_min_s * 50 * 0.5
    assert abs(np.median(x_still) - 100.0) < 5.0


def test_height_function_makes_grade_pitch():
    def hills(x, y):
        return 3.0 * np.sin(x / 80.0) + 0.01 * y

    path = np.stack([np.linspace(0, 600, 200), np.zeros(200)], axis=1)
    cfg = SpeedProfileConfig(stop_spacing_m=0.0, pitch_per_accel_rad_per_mps2=0.0, roll_per_accel_rad_per_mps2=0.0)
    m = motion_along_path(path, cfg, np.random.default_rng(0), height_fn=hills)
    x = m.position_world_m[:, 0]
    np.testing.assert_allclose(m.position_world_m[:, 2], hills(x, m.position_world_m[:, 1]), atol=1e-9)
    # heading east: pitch = -atan(dz/dx), roll = atan(dz/dy) (left = north)
    np.testing.assert_allclose(m.rpy_rad[:, 1], -np.arctan(3.0 / 80.0 * np.cos(x / 80.0)), atol=1e-5)
    np.testing.assert_allclose(m.rpy_rad[:, 0], np.arctan(0.01), atol=1e-5)
    t = np.linspace(5, m.t_s[-1] - 5, 200)
    a, b, c = m.at(t - 1e-4), m.at(t), m.at(t + 1e-4)
    np.testing.assert_allclose((c.position_world_m - a.position_world_m) / 2e-4, b.velocity_world_mps, atol=1e-5)
    np.testing.assert_allclose((c.velocity_world_mps - a.velocity_world_mps) / 2e-4, b.accel_world_mps2, atol=1e-4)


def _so3_exp_rows(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for rotation vectors of shape (N, 3), written here (not geoloc's)."""
    th = np.linalg.norm(phi, axis=1)[:, None, None]
    K = np.zeros((len(phi), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    K -= K.transpose(0, 2, 1)
    # sin(t)/t and (1 - cos t)/t^2 = sinc(t/2)^2 / 2, finite at t = 0
    return np.eye(3) + np.sinc(th / np.pi) * K + 0.5 * np.sinc(th / (2 * np.pi)) ** 2 * (K @ K)


def test_poses_match_integrated_velocity_and_body_rate(drive):
    """poses() at 10 Hz equal the integrals of the 100 Hz velocity and body angular velocity, and point along v."""
    T = drive.at(drive.t_s[::10]).poses().T_world_body
    assert T.shape == (len(drive.t_s[::10]), 4, 4)
    dt = np.diff(drive.t_s)[:, None]
    v, a = drive.velocity_world_mps, drive.accel_world_mps2
    # positions: trapezoid rule with its end correction (exact to O(dt^4)) from the first position
    dp = 0.5 * (v[1:] + v[:-1]) * dt - (a[1:] - a[:-1]) * dt**2 / 12
    p = drive.position_world_m[0] + np.vstack([np.zeros((1, 3)), np.cumsum(dp, axis=0)])
    np.testing.assert_allclose(T[:, :3, 3], p[::10], atol=1e-6)
    # rotations: R' = R [w]x, stepped with the midpoint rate from the first pose only
    w = drive.angular_velocity_body_radps
    dR = _so3_exp_rows(0.5 * (w[1:] + w[:-1]) * dt)
    R = [T[0, :3, :3]]
    for step in dR:
        R.append(R[-1] @ step)
    R = np.array(R)[::10]
    assert np.ptp(np.unwrap(drive.rpy_rad[:, 2])) > 2.0  # it turns: an identity rotation would not pass
    np.testing.assert_allclose(T[:, :3, :3], R, atol=1e-5)
    # physical axes: body x along the velocity (no side slip); a left turn (a_lat > 0) lifts the left side
    # (body y axis up, roll > 0); braking dips the nose (body x axis down)
    sub = drive.at(drive.t_s[::10])
    vel, acc = sub.velocity_world_mps[:, :2], sub.accel_world_mps2[:, :2]
    speed = np.linalg.norm(vel, axis=1)
    moving = speed > 1.0
    x_axis, y_axis = T[:, :3, 0], T[:, :3, 1]
    cross = x_axis[:, 0] * vel[:, 1] - x_axis[:, 1] * vel[:, 0]
    np.testing.assert_allclose(cross[moving] / speed[moving], 0.0, atol=1e-9)
    assert np.all(np.sum(x_axis[moving, :2] * vel[moving], axis=1) > 0)
    a_lat = (vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0]) / np.maximum(speed, 1e-6)
    a_long = np.sum(vel * acc, axis=1) / np.maximum(speed, 1e-6)
    turning, braking = moving & (np.abs(a_lat) > 0.3), moving & (a_long < -0.3)
    assert turning.sum() > 20 and braking.sum() > 20
    assert np.all(np.sign(y_axis[turning, 2]) == np.sign(a_lat[turning]))
    assert np.all(x_axis[braking, 2] < 0)


def test_at_poses_and_interpolation(drive):
    """at() at the sample times returns the samples; without the evaluator it interpolates closely."""
    sub = drive.at(drive.t_s[::10])
    np.testing.assert_allclose(sub.position_world_m, drive.position_world_m[::10], atol=1e-12)
    # without the evaluator, at() interpolates: close to exact on a 100 Hz grid
    plain = VehicleMotion(
        drive.t_s,
        drive.position_world_m,
        drive.velocity_world_mps,
        drive.accel_world_mps2,
        drive.rpy_rad,
        drive.angular_velocity_body_radps,
    )
    t = np.linspace(1.0, 200.0, 777)
    np.testing.assert_allclose(plain.at(t).position_world_m, drive.at(t).position_world_m, atol=1e-4)
    with pytest.raises(ValueError, match="outside"):
        drive.at([drive.t_s[-1] + 1.0])


def test_deterministic_and_bad_input():
    a = random_drive_motion(5, 30.0)
    b = random_drive_motion(5, 30.0)
    np.testing.assert_array_equal(a.position_world_m, b.position_world_m)
    assert a.duration_s == pytest.approx(30.0)
    p = random_path(np.random.default_rng(1), 500.0)
    assert p.shape[1] == 2 and np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)) >= 500.0
    with pytest.raises(ValueError, match="shape"):
        motion_along_path(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="long"):
        motion_along_path(np.array([[0.0, 0.0], [5.0, 0.0]]))
    with pytest.raises(ValueError, match="non-finite"):
        motion_along_path(np.array([[0.0, 0.0], [np.nan, 0.0]]))
