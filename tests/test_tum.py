import gtsam
import numpy as np
import pytest

from geoloc.geometry import make_T, rpy_to_R
from geoloc.io.tum import R_to_quat_xyzw, quat_xyzw_to_R, read_tum, write_tum


def _random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    rpy = rng.uniform(-np.pi, np.pi, (n, 3))
    rpy[:, 1] /= 2.0
    R = rpy_to_R(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    return make_T(R, rng.normal(0, 500, (n, 3)))


def test_round_trip(tmp_path):
    T = _random_poses(200)
    T[0, :3, :3] = np.diag([1.0, -1.0, -1.0])  # 180 degrees about x: the trace branch is not taken
    t = 1.6e9 + np.arange(200) * 0.1
    p = write_tum(tmp_path / "out" / "ekf.tum", t, T, comment="estimator: ekf")
    assert p.read_text().startswith("# estimator: ekf\n")
    back = read_tum(p)
    np.testing.assert_allclose(back.t_s, t, atol=1e-6)
    np.testing.assert_allclose(back.T_world_body, T, atol=2e-6)
    assert not list((tmp_path / "out").glob(".*tmp*"))  # atomic: no temporary left


def test_quaternion_convention_matches_gtsam():
    for T in _random_poses(20, seed=1):
        q = gtsam.Rot3(T[:3, :3]).toQuaternion()
        ref = np.array([q.x(), q.y(), q.z(), q.w()])
        ref = ref if ref[3] >= 0 else -ref
        np.testing.assert_allclose(R_to_quat_xyzw(T[:3, :3])[0], ref, atol=1e-9)
    np.testing.assert_allclose(quat_xyzw_to_R(np.array([[0, 0, np.sin(0.5), np.cos(0.5)]]))[0], rpy_to_R(0, 0, 1.0))


def test_bad_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_tum(tmp_path / "missing.tum")
    f = tmp_path / "bad.tum"
    f.write_text("# c\n0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match=r"bad\.tum:3: expected 8 values"):
        read_tum(f)
    f.write_text("1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n")
    with pytest.raises(ValueError, match=r":2: timestamp 0.5 does not increase"):
        read_tum(f)
    f.write_text("1 0 0 x 0 0 0 1\n")
    with pytest.raises(ValueError, match=r":1: not a number"):
        read_tum(f)
    with pytest.raises(ValueError, match="shape"):
        write_tum(tmp_path / "x.tum", np.zeros(2), np.zeros((3, 4, 4)))
