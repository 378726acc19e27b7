from dataclasses import dataclass, field

import numpy as np
import pytest

from geoloc.config import ConfigError, load_config, to_yaml
from geoloc.types import ImuSamples, MeiIntrinsics, PinholeIntrinsics, PoseMeasurement, PoseSeries


def test_imu_rejects_backwards_time():
    with pytest.raises(ValueError, match="not strictly increasing at sample 2"):
        ImuSamples([0.0, 0.01, 0.005], np.zeros((3, 3)), np.zeros((3, 3)))
    imu = ImuSamples(np.arange(10) * 0.01, np.zeros((10, 3)), np.zeros((10, 3)))
    assert len(imu.slice_time(0.02, 0.05)) == 3
    np.testing.assert_array_equal(imu.rows(2, 5).t_s, imu.t_s[2:5])
    assert not imu.t_s.flags.writeable


def test_pose_series_shape_check():
    with pytest.raises(ValueError, match="expected shape"):
        PoseSeries([0.0, 1.0], np.zeros((3, 4, 4)))


def test_measurement_validation():
    m = PoseMeasurement(1.0, [1, 2], 0.3, np.diag([1.0, 1.0, 0.01]))
    assert m.has_yaw and np.allclose(m.z, [1, 2, 0.3])
    p = PoseMeasurement(1.0, [1, 2], None, np.eye(2))
    assert not p.has_yaw and p.z.shape == (2,)
    with pytest.raises(ValueError, match="positive definite"):
        PoseMeasurement(1.0, [1, 2], 0.0, np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="expected shape"):
        PoseMeasurement(1.0, [1, 2], None, np.eye(3))
    with pytest.raises(ValueError, match="non-finite"):
        PoseMeasurement(1.0, [np.nan, 2], None, np.eye(2))


def test_pinhole_projection():
    cam = PinholeIntrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
    uv, valid = cam.project(np.array([[0.0, 0.0, 10.0], [1.0, 0.0, 10.0], [0.0, 0.0, -5.0], [100.0, 0, 1.0]]))
    assert np.allclose(uv[0], [319.5, 239.5]) and np.allclose(uv[1], [369.5, 239.5])
    assert valid.tolist() == [True, True, False, False]


def test_mei_projection_reduces_to_pinhole():
    # xi = 0 and no distortion: the MEI model is a pinhole camera
    mei = MeiIntrinsics(0.0, 0, 0, 0, 0, 500.0, 500.0, 319.5, 239.5, 640, 480)
    pin = PinholeIntrinsics(500.0, 500.0, 319.5, 239.5, 640, 480)
    pts = np.random.default_rng(0).uniform([-2, -2, 3], [2, 2, 20], size=(50, 3))
    assert np.allclose(mei.project(pts)[0], pin.project(pts)[0])


@dataclass
class _Inner:
    sigma_m: float = 1.0


@dataclass
class _Schema:
    name: str = "x"
    rate_hz: float = 10.0
    inner: _Inner = field(default_factory=_Inner)


def test_config_file_and_overrides(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("rate_hz: 5.0\ninner:\n  sigma_m: 2.0\n")
    cfg = load_config(_Schema, f, ["inner.sigma_m=3.5"])
    assert isinstance(cfg, _Schema) and cfg.rate_hz == 5.0 and cfg.inner.sigma_m == 3.5
    assert "sigma_m: 3.5" in to_yaml(cfg)


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(_Schema, tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="bogus"):
        load_config(_Schema, None, ["bogus=1"])
    with pytest.raises(ConfigError, match="rate_hz"):
        load_config(_Schema, None, ["rate_hz=fast"])
    with pytest.raises(ConfigError, match="key=value"):
        load_config(_Schema, None, ["rate_hz"])


def test_cli_help(capsys):
    from runners.cli import main

    assert main([]) == 0
    assert "COMMAND" in capsys.readouterr().out


@dataclass
class _Checked:
    rate_hz: float = 10.0

    def __post_init__(self):
        if self.rate_hz <= 0:
            raise ValueError(f"rate_hz={self.rate_hz}: must be positive")


def test_config_post_init_errors_name_the_file(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("rate_hz: -1.0\n")
    with pytest.raises(ConfigError, match=r"c\.yaml.*rate_hz=-1.0: must be positive"):
        load_config(_Checked, f)


def test_drive_slice_time_keeps_every_stream_inside_the_interval():
    import numpy as _np

    from geoloc.types import Drive, ImuSamples, PoseMeasurement, PoseSeries

    t = _np.arange(0.0, 10.0, 0.5)
    imu = ImuSamples(t, _np.zeros((len(t), 3)) + [0, 0, 9.81], _np.zeros((len(t), 3)))
    gt = PoseSeries(t, _np.repeat(_np.eye(4)[None], len(t), axis=0))
    meas = tuple(PoseMeasurement(float(s), _np.zeros(2), None, _np.eye(2)) for s in t[::4])
    part = Drive(name="d", imu=imu, ground_truth=gt, measurements=meas).slice_time(2.0, 6.0)
    assert part.imu.t_s[0] == 2.0 and part.imu.t_s[-1] == 5.5
    assert list(part.ground_truth.t_s) == list(t[(t >= 2.0) & (t < 6.0)])
    assert [m.t_s for m in part.measurements] == [2.0, 4.0]
