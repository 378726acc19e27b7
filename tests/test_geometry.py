import numpy as np
import pytest

from geoloc.geometry import (
    R_to_rpy,
    T_from_xy_yaw,
    inv_T,
    make_T,
    rot_z,
    rpy_to_R,
    se2_from_xy_yaw,
    transform_points,
    unit_from_azimuth_elevation,
    wrap_angle_rad,
    xy_yaw_of_T,
)


def random_T(rng):
    return make_T(rpy_to_R(*rng.uniform(-0.5, 0.5, 3)), rng.normal(size=3) * 10)


def test_composition_and_inverse():
    rng = np.random.default_rng(1)
    T_a_b, T_b_c = random_T(rng), random_T(rng)
    p_c = rng.normal(size=(5, 3))
    T_a_c = T_a_b @ T_b_c
    assert np.allclose(transform_points(T_a_c, p_c), transform_points(T_a_b, transform_points(T_b_c, p_c)))
    assert np.allclose(inv_T(T_a_b) @ T_a_b, np.eye(4))
    batch = np.stack([random_T(rng) for _ in range(4)])
    assert np.allclose(inv_T(batch) @ batch, np.eye(4))


def test_rpy_round_trip_and_order():
    rng = np.random.default_rng(2)
    rpy = rng.uniform([-1, -1.4, -3], [1, 1.4, 3], size=(20, 3))
    R = rpy_to_R(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    assert np.allclose(np.stack(R_to_rpy(R), axis=1), rpy)
    # yaw only: x axis turns counter-clockwise towards y
    assert np.allclose(rpy_to_R(0.0, 0.0, np.pi / 2) @ [1, 0, 0], [0, 1, 0])


def test_planar_helpers():
    T = T_from_xy_yaw(3.0, -2.0, 0.7)
    assert np.allclose(xy_yaw_of_T(T), [3.0, -2.0, 0.7])
    S = se2_from_xy_yaw(3.0, -2.0, 0.7)
    assert np.allclose(S[:2, :2], rot_z(0.7)[:2, :2])
    assert np.allclose(S[:2, 2], [3.0, -2.0])


@pytest.mark.parametrize(
    ("a", "w"), [(np.pi, -np.pi), (3 * np.pi / 2, -np.pi / 2), (-0.1, -0.1), (7.0, 7.0 - 2 * np.pi)]
)
def test_wrap(a, w):
    assert wrap_angle_rad(a) == pytest.approx(w)


def test_unit_from_azimuth_elevation():
    np.testing.assert_allclose(unit_from_azimuth_elevation(np.pi / 2, 0.0), [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(unit_from_azimuth_elevation(0.3, np.pi / 2), [0.0, 0.0, 1.0], atol=1e-15)
    az, el = np.meshgrid(np.linspace(-3, 3, 7), np.linspace(-1.5, 1.5, 5), indexing="ij")
    d = unit_from_azimuth_elevation(az, el)
    assert d.shape == (7, 5, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.arctan2(d[..., 1], d[..., 0]), az, atol=1e-12)
    np.testing.assert_allclose(np.arcsin(d[..., 2]), el, atol=1e-12)
