"""Single-frame registration end to end: ``geoloc register`` on a tiny simulated drive (learned, untrained, NCC),
its output files, the shipped default model, and model files that are missing or wrong."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from train_fixtures import TINY_SIM

from geoloc.io.generic_csv import read_measurements_csv
from geoloc.model.config import ModelConfig
from geoloc.model.registration import default_model_path, load_model, save_model
from geoloc.sim.drive import load_simulation_config, simulate_drive
from runners.cli import main as cli_main

TINY = ["seed=12", "style=suburban", *TINY_SIM]


@pytest.fixture(scope="module")
def tiny_drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny_register")
    simulate_drive(root, load_simulation_config("sim/default.yaml", TINY), progress=False)
    return root


def _run_register(drive, out, *extra):
    return cli_main(["register", str(drive), "--out", str(out), "--no-progress", *extra])


@pytest.mark.slow
@pytest.mark.parametrize("args", [["--model", "untrained"], ["--method", "ncc"], []])
def test_register_writes_its_outputs(tiny_drive, tmp_path, args):
    """Every frame registered; measurements.csv reads back in the generic format; registrations.csv has the
    issue's columns plus errors; registration.json has recall, errors, speed, memory, model."""
    if not args and not default_model_path().exists():
        pytest.fail(f"the shipped model {default_model_path()} is missing")
    out = tmp_path / "reg"
    assert _run_register(tiny_drive, out, "--seed", "3", *args) == 0
    meas = read_measurements_csv(out / "measurements.csv")
    assert len(meas) == 4 and all(m.has_yaw for m in meas)
    header = (out / "registrations.csv").read_text().splitlines()[0].split(",")
    assert header[:9] == ["frame", "t_s", "prior_x_m", "prior_y_m", "prior_yaw_rad", "x_m", "y_m", "yaw_rad", "score"]
    assert "pos_err_m" in header and "yaw_err_deg" in header
    summary = json.loads((out / "registration.json").read_text())
    for key in ("recall_1m", "recall_3m", "recall_1deg", "recall_3deg", "median_pos_err_m", "frames_per_s",
                "peak_memory_mb", "model", "method"):  # fmt: skip
        assert key in summary
    rows = np.loadtxt(out / "registrations.csv", delimiter=",", skiprows=1)
    prior, est = rows[:, 2:4], rows[:, 5:7]
    assert np.all(np.linalg.norm(est - prior, axis=1) <= ModelConfig().search_radius_m * np.sqrt(2) + 1e-6)


@pytest.mark.slow
def test_register_accumulates_earlier_frames(tiny_drive, tmp_path, monkeypatch):
    """--accumulate-s: each frame after the first gets the earlier frames of the window (each lifted once), moved by
    the relative ground truth into its grid; the run records the window."""
    from geoloc.model.registration import Registrator

    counts, lifts = [], []
    volume, lift = Registrator.volume, Registrator.lift
    monkeypatch.setattr(
        Registrator, "volume", lambda self, g, c, past=(): counts.append(len(past)) or volume(self, g, c, past)
    )
    monkeypatch.setattr(Registrator, "lift", lambda self, g: lifts.append(1) or lift(self, g))
    out = tmp_path / "acc"
    assert _run_register(tiny_drive, out, "--method", "ncc", "--accumulate-s", "1.5") == 0
    summary = json.loads((out / "registration.json").read_text())
    assert summary["accumulate_s"] == 1.5 and summary["frames"] == 4
    assert counts[0] == 0 and all(c >= 1 for c in counts[1:]) and len(lifts) == 4, (counts, lifts)


def test_model_file_round_trip_and_errors(tmp_path):
    model, info = load_model("untrained", ModelConfig(feature_dim=4))
    path = save_model(tmp_path / "m.pt", model, {"steps": 7})
    again, info2 = load_model(path)
    assert info2 == {"steps": 7} and again.cfg.feature_dim == 4
    for (k, a), b in zip(model.state_dict().items(), again.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_model(tmp_path / "nope.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt.*format"):
        load_model(tmp_path / "other.pt")
    bad = torch.load(path, weights_only=True)
    bad["config"]["feature_dim"] = 5
    torch.save(bad, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="bad.pt.*state_dict"):
        load_model(tmp_path / "bad.pt")
    # a corrupt file, and a pickle with code in it: "not a model file", never torch's advice to load unsafely
    (tmp_path / "corrupt.pt").write_bytes(path.read_bytes()[:5000])
    import pickle

    (tmp_path / "code.pt").write_bytes(pickle.dumps(tmp_path))  # an object torch's weights-only loader refuses
    for name in ("corrupt.pt", "code.pt"):
        with pytest.raises(ValueError, match=f"{name}: not a geoloc model file") as err:
            load_model(tmp_path / name)
        assert "weights_only=False" not in str(err.value) and "weights_only" not in str(err.value).replace(
            "weights-only", ""
        )


def test_the_shipped_model_loads():
    path = default_model_path()
    assert path.is_file(), f"{path} missing: the package ships its default model"
    assert path.stat().st_size <= 20 * 1024 * 1024
    model, info = load_model()
    assert info.get("steps", 0) > 0 and not model.training
