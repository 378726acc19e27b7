import gtsam  # noqa: F401  (a hard dependency, and the shipper of the logs: missing must fail)
import numpy as np
import pytest

from geoloc.io.generic_csv import read_generic_drive
from runners.cli import main


def test_convert_gtsam_kitti_every_10(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["convert", "gtsam-kitti", "--out", str(out), "--every-n", "10"]) == 0
    printed = capsys.readouterr().out
    drive = read_generic_drive(out)
    n_gt, n_meas = len(drive.ground_truth), len(drive.measurements)
    assert n_meas == -(-n_gt // 10)  # epochs 0, 10, 20, ...: ten times fewer
    assert [m.t_s for m in drive.measurements] == list(drive.ground_truth.t_s[::10])
    assert all(not m.has_yaw for m in drive.measurements)
    t = drive.imu.t_s
    assert 1.0 / np.median(np.diff(t)) == pytest.approx(100.0, abs=0.1)
    assert t[-1] - t[0] == pytest.approx(469.6, abs=0.05)
    assert drive.anchor is None and not (out / "geo.json").exists()
    for figure in (f"{len(t)} samples", "100.0 Hz", "469.6 s", f"{n_gt} epochs", f"measurements: {n_meas}"):
        assert figure in printed


def test_convert_options_and_errors(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["convert", "gtsam-kitti", "--out", str(out), "--gps-sigma-m", "1.5"]) == 0
    drive = read_generic_drive(out)
    assert len(drive.measurements) == len(drive.ground_truth)
    np.testing.assert_array_equal(drive.measurements[0].cov, np.eye(2) * 2.25)
    assert main(["convert"]) == 2  # no format: help
    assert "gtsam-kitti" in capsys.readouterr().out
    for bad in (["--every-n", "0"], ["--gps-sigma-m", "-1"], ["--gps-sigma-m", "nan"]):
        with pytest.raises(SystemExit) as err:
            main(["convert", "gtsam-kitti", "--out", str(out), *bad])
        assert err.value.code == 2


def test_convert_into_a_file_is_an_error(tmp_path, caplog):
    out = tmp_path / "a_file"
    out.write_text("keep me\n")
    assert main(["convert", "gtsam-kitti", "--out", str(out), "--every-n", "10"]) == 1
    assert f"{out}: exists and is not a folder" in caplog.text
    assert out.read_text() == "keep me\n"
