"""Inputs that parse but are wrong, and output folders: every case through ``geoloc track`` as a user runs it.

Each case of :data:`CASES` breaks a small generic CSV drive (or the output folder) the way a user's would be
broken, runs the CLI and checks the exit code, the message (names the file and the cause, no traceback) and that
an earlier run's outputs are neither lost nor mixed. docs/bad_inputs.md is the table of these cases; regenerate it
with ``python tests/test_bad_inputs.py > docs/bad_inputs.md`` (a test checks that it lists every case).
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.estimation.interface import EstimationError, InitialState, StateEstimate, run_estimator  # noqa: E402
from geoloc.io.atomic import to_json  # noqa: E402
from geoloc.io.generic_csv import write_generic_drive  # noqa: E402
from geoloc.io.run_folder import MANIFEST, OutputFolder, OutputFolderError  # noqa: E402
from geoloc.sim.imu import ImuNoiseConfig, simulate_imu  # noqa: E402
from geoloc.sim.measurements import simulate_pose_measurements  # noqa: E402
from geoloc.sim.motion import random_drive_motion  # noqa: E402
from geoloc.types import Drive, ImuSamples, PoseSeries  # noqa: E402
from runners.cli import main  # noqa: E402

DOC = Path(__file__).resolve().parents[1] / "docs" / "bad_inputs.md"


@lru_cache(maxsize=1)
def _drive() -> Drive:
    motion = random_drive_motion(seed=21, duration_s=30.0)
    imu = simulate_imu(motion, None, ImuNoiseConfig(), np.random.default_rng(22))
    meas = simulate_pose_measurements(
        motion, 2.0, 0.5, np.deg2rad(0.5), np.random.default_rng(23), t_start_s=float(motion.t_s[0]) + 0.5
    )
    gt = motion.at(np.arange(motion.t_s[0], motion.t_s[-1], 0.5)).poses()
    return Drive(name="sim", imu=imu, ground_truth=PoseSeries(gt.t_s, gt.T_world_body), measurements=meas)


# ------------------------------------------------------------------ editing a CSV drive as a user's goes wrong


def _table(path: Path) -> tuple[list[str], np.ndarray]:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    return header, np.array([[float(v) for v in line.split(",")] for line in lines[1:]]).reshape(-1, len(header))


def _write_table(path: Path, header: list[str], data: np.ndarray) -> None:
    path.write_text(",".join(header) + "\n" + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in data))


def _edit(name: str, fn: Callable[[list[str], np.ndarray], None]) -> Callable[[Path], None]:
    """An edit of ``name`` (in place, on the columns by header name)."""

    def edit(folder: Path) -> None:
        header, data = _table(folder / name)
        fn(header, data)
        _write_table(folder / name, header, data)

    return edit


def _cols(header: list[str], *prefixes: str) -> list[int]:
    return [i for i, h in enumerate(header) if h.startswith(prefixes)]


def _scale(name: str, factor: float, *prefixes: str) -> Callable[[Path], None]:
    def fn(header, data):
        data[:, _cols(header, *prefixes)] *= factor

    return _edit(name, fn)


def _shift(name: str, offset: float, *prefixes: str) -> Callable[[Path], None]:
    def fn(header, data):
        data[:, _cols(header, *prefixes)] += offset

    return _edit(name, fn)


def _set_cell(name: str, row: int, col: str, value: float) -> Callable[[Path], None]:
    def fn(header, data):
        data[row, header.index(col)] = value

    return _edit(name, fn)


def _both(*edits: Callable[[Path], None]) -> Callable[[Path], None]:
    def edit(folder: Path) -> None:
        for e in edits:
            e(folder)

    return edit


def _header_only(folder: Path) -> None:
    p = folder / "measurements.csv"
    p.write_text(p.read_text().splitlines()[0] + "\n")


def _latin1_comment(folder: Path) -> None:
    p = folder / "imu.csv"
    lines = p.read_text().splitlines(keepends=True)
    p.write_bytes(b"# IMU at 25 \xb0C\n" + "".join(lines).encode())


def _utf16(folder: Path) -> None:
    p = folder / "measurements.csv"
    p.write_bytes(p.read_text().encode("utf-16"))


@dataclass(frozen=True)
class Case:
    """One bad input.

    Attributes:
        name: short id (also the row of docs/bad_inputs.md).
        what: the mistake, as the docs table says it.
        edit: breaks the drive folder.
        exit_code: the CLI's expected exit status.
        says: text the message must contain (case-insensitive), beside the file or folder's name.
        overrides: extra CLI arguments.
        names: what the message must name (``drive``: the drive folder or one of its files).
        estimator: the estimator ``geoloc track`` runs.
    """

    name: str
    what: str
    edit: Callable[[Path], None]
    exit_code: int
    says: tuple[str, ...]
    overrides: tuple[str, ...] = ()
    names: str = "drive"
    estimator: str = "ekf"


CASES = (
    Case("clock", "measurements on another clock (every t_s + 10,000 s)", _shift("measurements.csv", 1e4, "t_s"), 1,
         ("only 0 of", "another clock")),
    Case("no_measurements", "a header-only measurements.csv", _header_only, 1, ("no measurements",)),
    Case("saturated_sample", "one accelerometer sample of 32767 among 3,000",
         _set_cell("imu.csv", 700, "ax_mps2", 32767), 0, ("replaced by their neighbours' median", "32767")),
    Case("huge_cell", "one cell of 1e300", _set_cell("imu.csv", 900, "wz_radps", 1e300), 0,
         ("replaced by their neighbours' median",)),
    Case("raw_counts", "the accelerometer in raw counts (x 1000)", _scale("imu.csv", 1000.0, "a"), 1,
         ("beyond what a vehicle imu reports", "raw sensor counts")),
    Case("accel_in_g", "the accelerometer in g", _scale("imu.csv", 1 / 9.80665, "a"), 1, ("in g",)),
    Case("no_gravity", "gravity removed from the accelerometer", _shift("imu.csv", -9.80665, "az"), 1,
         ("gravity looks removed",)),
    Case("gyro_deg", "the gyro in deg/s", _scale("imu.csv", 180 / np.pi, "w"), 1, ("deg/s",)),
    Case("t_ms", "every timestamp in milliseconds",
         _both(*(_scale(f, 1000.0, "t_s") for f in ("imu.csv", "measurements.csv", "groundtruth.csv"))), 1,
         ("milliseconds",)),
    Case("spike", "one isolated accelerometer spike of 80 m/s^2 (inside a vehicle IMU's range)",
         _set_cell("imu.csv", 1200, "ay_mps2", 80.0), 0, ("spike", "spike_policy=clip")),
    Case("degrees", "measurement positions in degrees",
         _both(_scale("measurements.csv", 1e-5, "x_m", "y_m"), _shift("measurements.csv", 48.0, "x_m", "y_m")), 1,
         ("degrees",)),
    Case("mm", "measurement positions in millimetres", _scale("measurements.csv", 1000.0, "x_m", "y_m"), 1,
         ("another unit",)),
    Case("utm_vs_local", "measurements in UTM, ground truth in a local frame",
         _shift("measurements.csv", 5.0e5, "x_m"), 1, ("different frames",)),
    Case("utm_everywhere", "measurements and ground truth both in UTM coordinates",
         _both(_shift("measurements.csv", 5.0e5, "x_m"), _shift("groundtruth.csv", 5.0e5, "x_m")), 0,
         ("looks like utm",)),
    Case("latin1", "a latin-1 byte (a degree sign) in a comment of imu.csv", _latin1_comment, 1,
         ("line 1", "0xb0", "iconv")),
    Case("utf16", "measurements.csv saved as UTF-16", _utf16, 1, ("utf-16", "iconv")),
    Case("gate_probability", "the override ekf gate_probability=2", lambda f: None, 1,
         ("gate_probability=2", "(0, 1)"), ("gate_probability=2",), names="none"),
    Case("negative_lag", "the override isam2 isam2.lag_s=-3", lambda f: None, 1, ("isam2.lag_s=-3", ">= 0"),
         ("isam2.lag_s=-3",), names="none", estimator="isam2"),
)  # fmt: skip


@pytest.fixture
def drive_dir(tmp_path) -> Path:
    folder = tmp_path / "drive"
    write_generic_drive(folder, _drive())
    return folder


def _run(args: list[str], caplog) -> tuple[int, str]:
    caplog.clear()
    with caplog.at_level(logging.INFO):
        code = main(args)
    return code, caplog.text


def _track(drive: Path, out: Path, *extra: str, estimator: str = "ekf") -> list[str]:
    return ["track", str(drive), "--estimator", estimator, "--out", str(out), "--no-progress", *extra]


@pytest.fixture(scope="module")
def clean_outputs(tmp_path_factory) -> dict[str, Path]:
    """A good run's output folder per estimator (made once), which a failed run must leave as it is."""
    root = tmp_path_factory.mktemp("clean")
    write_generic_drive(root / "drive", _drive())
    outs = {}
    for estimator in ("ekf", "isam2"):
        outs[estimator] = root / estimator
        assert main(_track(root / "drive", outs[estimator], estimator=estimator)) == 0
    return outs


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_bad_input(case: Case, drive_dir, tmp_path, caplog, clean_outputs):
    out = tmp_path / "out"
    shutil.copytree(clean_outputs[case.estimator], out)  # a good run's outputs, to survive a failed run
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    case.edit(drive_dir)
    code, text = _run(_track(drive_dir, out, *case.overrides, estimator=case.estimator), caplog)
    assert code == case.exit_code, text
    for s in case.says:
        assert s.lower() in text.lower(), text
    if case.names == "drive":
        assert str(drive_dir) in text, text
    assert "Traceback" not in text
    assert not [p for p in tmp_path.iterdir() if ".staging-" in p.name or ".old-" in p.name]
    if code != 0:  # the earlier run's outputs, whole
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    else:  # a result geoloc can defend: finite, strict JSON, close to the clean run's
        row = "ekf" if case.estimator == "ekf" else "isam2_online"
        metrics = json.loads((out / "metrics.json").read_text(), parse_constant=_refuse)
        clean = json.loads(before["metrics.json"], parse_constant=_refuse)
        assert metrics["estimators"][row]["ape_mean_m"] < 1.5 * clean["estimators"][row]["ape_mean_m"] + 0.1


def _refuse(token: str):
    raise AssertionError(f"non-strict JSON constant {token}")


# ------------------------------------------------------------------ output folders


def test_out_is_a_file(drive_dir, tmp_path, caplog):
    target = tmp_path / "results.txt"
    target.write_text("mine\n")
    code, text = _run(_track(drive_dir, target), caplog)
    assert code == 1 and "exists and is not a folder" in text and str(target) in text
    assert "epochs from" not in text  # refused before the drive was opened
    assert target.read_text() == "mine\n"


def test_out_with_other_files_is_refused(drive_dir, tmp_path, caplog):
    folder = tmp_path / "thesis"
    folder.mkdir()
    (folder / "chapter1.tex").write_text("x")
    code, text = _run(_track(drive_dir, folder), caplog)
    assert code == 1 and "not a geoloc output folder" in text
    assert [p.name for p in folder.iterdir()] == ["chapter1.tex"]


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_is_refused_before_work(drive_dir, tmp_path, caplog):
    out = tmp_path / "out"
    assert _run(_track(drive_dir, out), caplog)[0] == 0
    out.chmod(0o555)
    try:
        code, text = _run(_track(drive_dir, out), caplog)
    finally:
        out.chmod(0o755)
    assert code == 1 and "not writable" in text and str(out) in text
    assert "epochs from" not in text  # the drive was not even opened


def test_rerun_with_fewer_estimators_replaces_the_folder(drive_dir, tmp_path, caplog):
    out = tmp_path / "out"
    args = ["compare", str(drive_dir), "--out", str(out), "--no-progress", "--estimators", "imu_only,ekf"]
    assert _run(args, caplog)[0] == 0
    assert {"imu_only.tum", "ekf.tum", MANIFEST} <= {p.name for p in out.iterdir()}
    assert _run([*args[:-1], "ekf"], caplog)[0] == 0
    names = {p.name for p in out.iterdir()}
    assert "imu_only.tum" not in names and "ekf.tum" in names
    manifest = json.loads((out / MANIFEST).read_text())
    assert sorted(manifest["files"]) == sorted(names - {MANIFEST})


def test_a_write_failing_part_way_keeps_the_previous_run(drive_dir, tmp_path, caplog, monkeypatch):
    out = tmp_path / "out"
    assert _run(_track(drive_dir, out), caplog)[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("geoloc.plots.plot_errors", broken)  # after the TUM and JSON files are written
    code, text = _run(_track(drive_dir, out), caplog)
    assert code == 1 and "No space left on device" in text
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


def test_output_folder_library(tmp_path):
    (tmp_path / "x").write_text("")
    with pytest.raises(OutputFolderError, match="not a folder"):
        OutputFolder(tmp_path / "x", "test")
    folder = OutputFolder(tmp_path / "new" / "deeper", "test")
    (folder.staging / "a.txt").write_text("a")
    assert not (tmp_path / "new" / "deeper").exists()  # nothing visible before the commit
    folder.commit({"k": 1})
    assert json.loads((tmp_path / "new" / "deeper" / MANIFEST).read_text())["files"] == ["a.txt"]
    again = OutputFolder(tmp_path / "new" / "deeper", "test")  # an earlier run's folder is accepted ...
    again.abort()
    assert (tmp_path / "new" / "deeper" / "a.txt").is_file()  # ... and untouched by an aborted run
    assert not again.staging.exists()


# ------------------------------------------------------------------ no silent garbage out


class _NanAfter:
    """An estimator whose state turns non-finite at its third epoch."""

    name = "nan_after"

    def initialize(self, t0_s, initial):
        self.n = 0

    def add_imu(self, samples):
        pass

    def step(self, t_s, measurement=None):
        self.n += 1
        T = np.eye(4)
        if self.n >= 3:
            T[0, 3] = np.nan
        return StateEstimate(t_s, T, np.eye(3), np.zeros(3))


def test_non_finite_state_names_the_epoch_and_inputs():
    d = _drive()
    with pytest.raises(EstimationError, match=r"nan_after: non-finite state at the epoch t=1\.500 s.*last IMU"):
        run_estimator(_NanAfter(), d.imu, d.measurements, InitialState(np.eye(4), np.eye(3)), 0.0)


def test_solver_errors_become_one_message(drive_dir, tmp_path, caplog, monkeypatch):
    def fail(self, t_s, measurement=None):
        raise RuntimeError("Indeterminate linear system detected while working near variable 7\nmore lines")

    monkeypatch.setattr("geoloc.estimation.ekf.EkfEstimator.step", fail)
    code, text = _run(_track(drive_dir, tmp_path / "out"), caplog)
    assert code == 1 and "ekf: RuntimeError: Indeterminate linear system" in text and "more lines" not in text
    assert "Traceback" not in text


def test_json_is_strict():
    text = to_json({"a": float("nan"), "b": np.float32(np.inf), "c": np.array([1.0, -np.inf])})
    assert json.loads(text, parse_constant=_refuse) == {"a": None, "b": None, "c": [1.0, None]}


def test_imu_checks_accept_a_real_vehicle_imu():
    from geoloc.estimation.validate import check_plausibility
    from geoloc.io.gtsam_kitti import read_gtsam_kitti_imu

    imu = read_gtsam_kitti_imu()
    assert isinstance(check_plausibility(imu, source="KITTI"), ImuSamples)


def test_docs_table_lists_every_case():
    text = DOC.read_text()
    assert text.startswith("# Bad inputs"), "docs/bad_inputs.md: regenerate it (python tests/test_bad_inputs.py)"
    for case in CASES:
        assert f"`{case.name}`" in text, f"docs/bad_inputs.md lacks the case {case.name}"


def _markdown() -> str:
    """docs/bad_inputs.md: every case, run now, with what geoloc says."""
    import tempfile

    rows = []
    for case in CASES:
        with tempfile.TemporaryDirectory() as tmp:
            drive = Path(tmp) / "drive"
            write_generic_drive(drive, _drive())
            case.edit(drive)
            handler = _Collect()
            logging.getLogger().addHandler(handler)
            logging.getLogger().setLevel(logging.INFO)
            try:
                with contextlib.redirect_stdout(io.StringIO()):  # the error tables are not part of the message
                    code = main(_track(drive, Path(tmp) / "out", *case.overrides, estimator=case.estimator))
            finally:
                logging.getLogger().removeHandler(handler)
            said = [r for r in handler.records if r.levelno >= logging.WARNING]
            msg = " / ".join(r.getMessage() for r in said).replace(str(drive), "DRIVE").replace(tmp, "TMP")
            rows.append(f"| `{case.name}` | {case.what} | {code} | {msg.replace('|', chr(92) + '|')} |")
    shutil.rmtree(Path(tempfile.gettempdir()) / "geoloc_bad_inputs", ignore_errors=True)
    head = (
        "# Bad inputs: what geoloc says\n\n"
        "Every row is a case of `tests/test_bad_inputs.py`, run on a 30 s simulated generic CSV drive with\n"
        "`geoloc track DRIVE --estimator ekf --out OUT` (isam2 where the case names it); the message is what\n"
        "geoloc printed (warnings and errors), the drive's folder shown as DRIVE. Exit code 0 means geoloc went on\n"
        "with a result it can defend (the test checks it is within 1.5x + 0.1 m of the clean drive's); otherwise\n"
        "OUT keeps the previous run's outputs. Regenerate: `python tests/test_bad_inputs.py > docs/bad_inputs.md`.\n\n"
        "| case | input | exit | geoloc says |\n|---|---|---|---|\n"
    )
    return head + "\n".join(rows) + "\n" + _OUTPUT_ROWS


_OUTPUT_ROWS = """
Output folders (tests `test_out_*`, `test_rerun_*`, `test_a_write_failing_*`; policy in geoloc/io/run_folder.py):

| case | exit | geoloc says / does |
|---|---|---|
| `--out` names an existing file | 1 | `--out OUT: exists and is not a folder; name a new folder`, before any work |
| `--out` is a folder of other files | 1 | `... not a geoloc output folder (no geoloc_run.json) ...`; nothing touched |
| `--out` is read-only | 1 | `--out OUT: the folder is not writable`, before the drive is opened |
| a write fails part-way (disk full) | 1 | the error in one line; OUT keeps the previous run, no staging folder left |
| rerun with fewer estimators | 0 | OUT replaced whole: no old trajectories beside the new comparison.json |
| an estimator fails (solver error) | 1 | `ekf: RuntimeError: ... at the epoch t=... s; last IMU sample ...` |
"""


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record):
        self.records.append(record)


if __name__ == "__main__":
    print(_markdown(), end="")
