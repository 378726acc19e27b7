"""Text encodings: every reader reads UTF-8 (with or without BOM) and names the file, line and fix otherwise."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import kitti_fixtures as kf
import numpy as np
import pytest

from geoloc.aerial.tiles import TileLayout, read_layout, write_layout
from geoloc.io.drive import open_drive
from geoloc.io.generic_csv import read_geo_json, write_generic_drive
from geoloc.io.kitti_common import read_kitti_calib, read_kitti_timestamps
from geoloc.io.oxts import read_oxts_record
from geoloc.io.text import TextEncodingError, read_lines, read_text
from geoloc.io.tum import read_tum
from geoloc.types import Drive, ImuSamples, PoseMeasurement

TEXT = "t_s,x\n# a comment\n1.0,2.0\n"


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _error(read, path: Path) -> str:
    with pytest.raises(TextEncodingError) as e:
        read(path)
    assert isinstance(e.value, ValueError)
    message = str(e.value)
    assert "\n" not in message and message.startswith(str(path))
    return message


# ---------------------------------------------------------------- read_text


def test_utf8_with_and_without_bom(tmp_path):
    assert read_text(_write(tmp_path / "a.csv", TEXT.encode())) == TEXT
    assert read_text(_write(tmp_path / "b.csv", b"\xef\xbb\xbf" + TEXT.encode())) == TEXT
    accented = "# 20 °C, Zürich\n1,2\n"
    assert read_text(_write(tmp_path / "c.csv", b"\xef\xbb\xbf" + accented.encode())) == accented


def test_universal_newlines_and_lines(tmp_path):
    path = _write(tmp_path / "a.csv", b"a\r\nb\rc\nd\x0ce\n")
    assert read_text(path) == "a\nb\nc\nd\x0ce\n"  # as Path.read_text()
    assert read_lines(path) == ["a", "b", "c", "d\x0ce"]  # as iterating over the opened file
    assert read_lines(_write(tmp_path / "b.csv", b"a\n\nb")) == ["a", "", "b"]
    assert read_lines(_write(tmp_path / "c.csv", b"")) == []


@pytest.mark.parametrize(
    "codec, found",
    [("utf-16", "UTF-16 LE"), ("utf-16-le", "UTF-16 LE"), ("utf-16-be", "UTF-16 BE"), ("utf-32", "UTF-32 LE")],
)
def test_utf16_and_utf32_with_bom(tmp_path, codec, found):
    data = TEXT.encode(codec)
    if not data.startswith((b"\xff\xfe", b"\xfe\xff")):
        data = ("\ufeff" + TEXT).encode(codec)  # the -le/-be codecs write no BOM: add one
    path = _write(tmp_path / "a.csv", data)
    message = _error(read_text, path)
    assert f"is {found} (it starts with a" in message and "byte-order mark" in message
    assert f"iconv -f {found.split()[0]} -t utf-8 {path} > {path}.utf8" in message
    assert "save it as UTF-8" in message


@pytest.mark.parametrize(
    "codec, found", [("utf-16-le", "UTF-16LE"), ("utf-16-be", "UTF-16BE"), ("utf-32-le", "UTF-32LE")]
)
def test_utf16_without_bom(tmp_path, codec, found):
    path = _write(tmp_path / "a.csv", TEXT.encode(codec))
    message = _error(read_text, path)
    assert "without a byte-order mark" in message and f"iconv -f {found} -t utf-8" in message


def test_nul_bytes_that_are_not_utf16_are_read(tmp_path):
    text = "a,b\n1,\x002\n" * 20
    assert read_text(_write(tmp_path / "a.csv", text.encode())) == text  # a reader then rejects the field


def test_latin1_byte_names_file_line_column_byte_and_fix(tmp_path):
    path = _write(tmp_path / "imu.csv", "t_s,x\n1.0,2.0\n# 20 °C\n".encode("latin-1"))
    message = _error(read_text, path)
    assert message.startswith(f"{path}, line 3: byte 0xb0 (column 6) is not valid UTF-8")
    assert "latin-1" in message and "'°'" in message
    assert f"iconv -f latin1 -t utf-8 {path} > {path}.utf8" in message


def test_cp1252_and_mixed_and_unknown(tmp_path):
    message = _error(read_text, _write(tmp_path / "a.csv", "a\n“x” 1°\n".encode("cp1252")))
    assert ", line 2: byte 0x93 (column 1)" in message and "cp1252" in message and "iconv -f cp1252" in message
    # valid UTF-8 elsewhere: converting the whole file would garble it
    message = _error(read_text, _write(tmp_path / "b.csv", "a ü\n".encode() + "b °\n".encode("latin-1")))
    assert ", line 2: byte 0xb0 (column 3)" in message and "mixes UTF-8" in message
    message = _error(read_text, _write(tmp_path / "c.csv", b"a\r\nb\r\n\x81\n"))
    assert ", line 3: byte 0x81 (column 1)" in message and "unknown encoding" in message


def test_what_names_the_kind_of_file(tmp_path):
    message = _error(lambda p: read_text(p, "TUM trajectory"), _write(tmp_path / "a.tum", "é".encode("latin-1")))
    assert "this TUM trajectory file looks like latin-1" in message


@pytest.mark.skipif(shutil.which("iconv") is None, reason="no iconv")
@pytest.mark.parametrize(
    "data",
    ["1,2\n# 20 °C\n".encode("latin-1"), "1,2\n# 20 °C\n".encode("utf-16"), "1,2\n# 20 °C\n".encode("utf-16-le")],
)
def test_the_suggested_command_converts_the_file(tmp_path, data):
    path = _write(tmp_path / "in put.csv", data)
    command = re.search(r"(iconv .*?\.utf8)", _error(read_text, path)).group(1)
    subprocess.run(command, shell=True, check=True)
    assert read_text(f"{path}.utf8") == "1,2\n# 20 °C\n"


# ---------------------------------------------------------------- through the readers


def _generic_drive(folder: Path) -> Path:
    t = 100.0 + 0.01 * np.arange(5)
    imu = ImuSamples(t, np.tile([0.0, 0.0, 9.81], (5, 1)), np.zeros((5, 3)))
    meas = tuple(PoseMeasurement(100.0 + i, (float(i), 0.0), 0.1, np.eye(3)) for i in range(3))
    write_generic_drive(folder, Drive(name="d", imu=imu, measurements=meas))
    return folder


def test_generic_drive_latin1_comment(tmp_path):
    folder = _generic_drive(tmp_path / "d")
    imu = folder / "imu.csv"
    lines = imu.read_text().splitlines(keepends=True)
    imu.write_bytes("".join(lines[:2]).encode() + "# sensor at 20 °C\n".encode("latin-1") + "".join(lines[2:]).encode())
    message = _error(open_drive, folder)
    assert message.startswith(f"{imu}, line 3: byte 0xb0 (column 16)") and "latin-1" in message and "iconv" in message


def test_generic_drive_utf16_measurements(tmp_path):
    folder = _generic_drive(tmp_path / "d")
    meas = folder / "measurements.csv"
    meas.write_bytes(meas.read_text().encode("utf-16"))
    message = _error(open_drive, folder)
    assert message.startswith(f"{meas}: the file is UTF-16 LE") and "iconv -f UTF-16 -t utf-8" in message


def test_generic_drive_utf8_bom_crlf_and_line_numbers(tmp_path):
    folder = _generic_drive(tmp_path / "d")
    expected = open_drive(folder)
    for name in ("imu.csv", "measurements.csv"):
        path = folder / name
        text = path.read_text()
        path.write_bytes(b"\xef\xbb\xbf" + ("# 20 °C, Zürich\n" + text).replace("\n", "\r\n").encode())
    drive = open_drive(folder)
    np.testing.assert_array_equal(drive.imu.accel_mps2, expected.imu.accel_mps2)
    np.testing.assert_array_equal([m.xy_m for m in drive.measurements], [m.xy_m for m in expected.measurements])
    # the reader's own line numbers are unchanged: comment 1, header 2, rows from 3
    imu = folder / "imu.csv"
    lines = imu.read_text(encoding="utf-8-sig").splitlines()
    lines[4] = lines[4].replace("9.81", "x", 1)
    imu.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(imu))}, line 5: column az_mps2: 'x' is not a number"):
        open_drive(folder)


def test_geo_json(tmp_path):
    path = _write(tmp_path / "geo.json", b'\xef\xbb\xbf{"lat_deg": 42.0, "lon_deg": -71.0}')
    assert read_geo_json(path).lat_deg == 42.0
    path.write_bytes('{"lat_deg": 42.0,\n "lon_deg": -71.0} \n'.encode("utf-16"))
    assert "this geo anchor file is UTF-16 LE" in _error(read_geo_json, path)


def test_tum(tmp_path):
    path = _write(tmp_path / "a.tum", "# pose ° \n0 0 0 0 0 0 0 1\n".encode("latin-1"))
    assert _error(read_tum, path).startswith(f"{path}, line 1: byte 0xb0 (column 8)")
    path.write_bytes("# pose ° \n0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n".encode())
    assert len(read_tum(path)) == 2
    path.write_bytes("0 0 0 0 0 0 0 1\n0 0 0 0 0 0 0 1\n".encode("utf-16-be"))
    assert "this TUM trajectory file looks like UTF-16 BE" in _error(read_tum, path)


def test_kitti_timestamps_oxts_and_calibration(tmp_path):
    m = kf.motion(3)
    kf.write_oxts_dir(tmp_path / "oxts", m)
    stamps = tmp_path / "oxts" / "timestamps.txt"
    data = stamps.read_bytes()
    stamps.write_bytes(data.replace(b"\n", b" \xb0\n", 2).replace(b" \xb0\n", b"\n", 1))  # bad byte ends line 2
    message = _error(read_kitti_timestamps, stamps)
    assert message.startswith(f"{stamps}, line 2: byte 0xb0 (column 31)") and "KITTI timestamps" in message

    record = tmp_path / "oxts" / "data" / "0000000001.txt"
    record.write_bytes(record.read_text().encode("utf-16"))
    assert _error(read_oxts_record, record).startswith(f"{record}: this OXTS record file is UTF-16 LE")

    calib = _write(tmp_path / "calib.txt", b"calib_time: 09-Jan-2012 13:57:47\nR: 1 0 0\n")
    assert read_kitti_calib(calib).text("calib_time") == "09-Jan-2012 13:57:47"
    calib.write_bytes(b"calib_time: 09-Jan-2012\nR: 1 0 0 \xb5\n")
    assert _error(read_kitti_calib, calib).startswith(f"{calib}, line 2: byte 0xb5 (column 10)")


def test_kitti_raw_drive_through_open_drive(tmp_path):
    drive = kf.write_kitti_raw_drive(tmp_path, n=2, cameras=(), lidar=False)
    assert len(open_drive(drive).imu) == 2
    stamps = drive / "oxts" / "timestamps.txt"
    stamps.write_bytes(stamps.read_bytes() + "# ° \n".encode("latin-1"))
    assert _error(open_drive, drive).startswith(f"{stamps}, line 3: byte 0xb0 (column 3)")


def test_tile_layout(tmp_path):
    path = write_layout(tmp_path, TileLayout(zoom=18, format="png", tile_size_px=256, attribution="Zürich"))
    assert read_layout(tmp_path).attribution == "Zürich"
    path.write_bytes(path.read_text().replace("\\u00fc", "ü").encode("latin-1"))  # json.dumps escapes it
    message = _error(read_layout, tmp_path)
    assert ", line " in message and "byte 0xfc" in message and "this tile layout file looks like latin-1" in message
