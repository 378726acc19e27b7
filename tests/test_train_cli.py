"""``geoloc train`` end to end on two tiny simulated towns: simulate, cache, train, validate, write the model; a
rerun resumes (finds the towns, the cache and the finished checkpoint) and changes nothing."""

from __future__ import annotations

import json

import pytest
from train_fixtures import TINY_SIM

from geoloc.model.registration import load_model
from runners.cli import main as cli_main

OVERRIDES = [
    "data.train=[{seed: 41, style: urban}]",
    "data.val=[{seed: 42, style: rural}]",
    "data.duration_s=3",
    "data.sim_overrides=[" + ", ".join(f"'{o}'" for o in TINY_SIM[1:]) + "]",
    "model.feature_dim=4",
    "model.aerial_size_px=64",
    "model.grid_size_px=48",
    "model.search_radius_m=4.0",
    "model.n_rotations=5",
    "steps=3",
    "checkpoint_every=1",
    "train_rotations=3",
    "val.every_steps=3",
    "val.frames=2",
    "threads=1",
]


@pytest.mark.slow
def test_train_command_end_to_end_and_resume(tmp_path):
    out = tmp_path / "train"
    assert cli_main(["train", "--out", str(out), "--no-progress", *OVERRIDES]) == 0
    model, info = load_model(out / "model.pt")
    assert info["steps"] == 3 and model.cfg.feature_dim == 4
    log = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    assert [e["step"] for e in log] == [1, 2, 3] and "recall_1m" in log[-1]["val"]
    assert (out / "towns" / "urban_41" / "town.json").is_file()
    mtime = (out / "train_log.jsonl").stat().st_mtime_ns
    assert cli_main(["train", "--out", str(out), "--no-progress", *OVERRIDES]) == 0  # resumes at step 3: no work
    again, info2 = load_model(out / "model.pt")
    assert info2["steps"] == 3 and (out / "train_log.jsonl").stat().st_mtime_ns == mtime
    for a, b in zip(model.state_dict().values(), again.state_dict().values(), strict=True):
        assert (a == b).all()


def test_bad_override_names_the_key(tmp_path):
    assert cli_main(["train", "--out", str(tmp_path), "model.feature_dims=4"]) == 1
