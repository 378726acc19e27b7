"""The trainer (geoloc.train.trainer) on the oracle fixture: determinism, exact resume from checkpoint.pt, refusal
of another model config, the loss going down, the model file it writes, and validation (geoloc.train.evaluate)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from train_fixtures import make_fixture

from geoloc.model.config import ModelConfig
from geoloc.model.registration import RegistrationModel, load_model
from geoloc.train.cache import CachedDrive
from geoloc.train.evaluate import evaluate_cached
from geoloc.train.samples import AugmentConfig
from geoloc.train.trainer import OptimConfig, TrainConfig, Trainer, ValConfig

# CPU arithmetic, also where a GPU is present (TrainConfig.device, when it exists): the checks are bit-exact
CPU = {"device": "cpu"} if "device" in TrainConfig.__dataclass_fields__ else {}


@pytest.fixture(scope="module")
def fixture_data(tmp_path_factory) -> tuple[ModelConfig, list[CachedDrive]]:
    return make_fixture(tmp_path_factory.mktemp("train_fixture"), n_frames=6, seed=0)


def train_config(model: ModelConfig, **overrides) -> TrainConfig:
    """A few steps, a checkpoint every step, no validation, one thread, 3 of the 5 rotations per step."""
    kw = dict(
        model=model,
        augment=AugmentConfig(shift_frac=0.3),
        val=ValConfig(every_steps=10**6),
        steps=3,
        checkpoint_every=1,
        threads=1,
        seed=0,
        train_rotations=3,
        **CPU,
    )
    kw.update(overrides)
    return TrainConfig(**kw)


def assert_same_tensors(a: dict, b: dict, what: str) -> None:
    assert a.keys() == b.keys(), what
    for k in a:
        assert torch.equal(a[k], b[k]), f"{what}: {k} differs"


def assert_same_nested(a, b, what: str) -> None:
    """Nested dicts / lists of tensors and plain values (an optimizer state dict) are identical."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), what
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), what
        for k in a:
            assert_same_nested(a[k], b[k], f"{what}.{k}")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), what
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same_nested(x, y, f"{what}[{i}]")
    else:
        assert a == b, f"{what}: {a!r} != {b!r}"


def run_steps(cfg: TrainConfig, drives: list[CachedDrive], out: Path, n: int) -> Trainer:
    tr = Trainer(cfg, drives, [], out, progress=False)
    for _ in range(n):
        tr.train_step()
    return tr


def test_deterministic(fixture_data, tmp_path):
    """Two trainers of the same seed give bit-identical weights (model and EMA) after 3 steps; another seed
    differs (the initialisation and every draw come from the seed)."""
    model, drives = fixture_data
    a = run_steps(train_config(model), drives, tmp_path / "a", 3)
    b = run_steps(train_config(model), drives, tmp_path / "b", 3)
    assert a.step == b.step == 3
    assert_same_tensors(a.model.state_dict(), b.model.state_dict(), "model")
    assert_same_tensors(a.ema.state_dict(), b.ema.state_dict(), "ema")
    c = run_steps(train_config(model, seed=1), drives, tmp_path / "c", 3)
    sa, sc = a.model.state_dict(), c.model.state_dict()
    assert any(not torch.equal(sa[k], sc[k]) for k in sa), "another seed must give other weights"


def test_resume_is_exact(fixture_data, tmp_path):
    """4 steps in one go equal 2 steps (cfg.steps=2, fit) resumed by a fresh trainer with cfg.steps=4 (fit loads
    checkpoint.pt): model, EMA, optimizer state, per-step losses and model.pt are identical.

    The learning-rate schedule depends on cfg.steps after the warm-up, so the two legs follow the same schedule only
    while the first lies within the warm-up (default 100 steps); test_resume_after_interruption covers the cosine
    phase."""
    model, drives = fixture_data
    one, two = tmp_path / "one", tmp_path / "two"
    a = Trainer(train_config(model, steps=4), drives, [], one, progress=False)
    a.fit()
    Trainer(train_config(model, steps=2), drives, [], two, progress=False).fit()
    assert torch.load(two / "checkpoint.pt", weights_only=True)["step"] == 2
    b = Trainer(train_config(model, steps=4), drives, [], two, progress=False)
    b.fit()
    assert a.step == b.step == 4
    assert_same_tensors(a.model.state_dict(), b.model.state_dict(), "model")
    assert_same_tensors(a.ema.state_dict(), b.ema.state_dict(), "ema")
    ca = torch.load(one / "checkpoint.pt", weights_only=True)
    cb = torch.load(two / "checkpoint.pt", weights_only=True)
    assert_same_nested(ca["optimizer"], cb["optimizer"], "optimizer")
    ma, info_a = load_model(one / "model.pt")
    mb, info_b = load_model(two / "model.pt")
    assert_same_tensors(ma.state_dict(), mb.state_dict(), "model.pt")
    assert info_a == info_b and info_a["steps"] == 4
    log_a = [json.loads(line) for line in (one / "train_log.jsonl").read_text().splitlines()]
    log_b = [json.loads(line) for line in (two / "train_log.jsonl").read_text().splitlines()]
    assert [e["step"] for e in log_b] == [1, 2, 3, 4]
    assert [e["loss"] for e in log_a] == [e["loss"] for e in log_b]


def test_resume_after_interruption(fixture_data, tmp_path):
    """A run of cfg.steps=5 stopped after its checkpoint at step 3 (past a 1-step warm-up, in the cosine phase)
    and resumed by a fresh trainer ends with the weights of the uninterrupted run."""
    model, drives = fixture_data
    cfg = train_config(model, steps=5, optim=OptimConfig(warmup_steps=1, lr=3e-3))
    a = Trainer(cfg, drives, [], tmp_path / "a", progress=False)
    a.fit()
    b = Trainer(cfg, drives, [], tmp_path / "b", progress=False)
    b.out_dir.mkdir(parents=True)
    for _ in range(3):
        b.train_step()
    b.save_checkpoint()  # what fit does at a checkpoint; the process then dies
    c = Trainer(cfg, drives, [], tmp_path / "b", progress=False)
    c.fit()
    assert c.step == 5
    assert_same_tensors(a.model.state_dict(), c.model.state_dict(), "model")
    assert_same_tensors(a.ema.state_dict(), c.ema.state_dict(), "ema")


def test_other_model_config_refuses_to_resume(fixture_data, tmp_path):
    """A checkpoint of another model config is not resumed (even one whose weights would fit): ValueError naming
    checkpoint.pt, before any step."""
    model, drives = fixture_data
    Trainer(train_config(model, steps=1), drives, [], tmp_path, progress=False).fit()
    other = replace(model, cov_temperature=model.cov_temperature * 2)  # same weight shapes
    tr = Trainer(train_config(other, steps=2), drives, [], tmp_path, progress=False)
    with pytest.raises(ValueError, match="checkpoint.pt"):
        tr.fit()
    assert tr.step == 0
    shapes = replace(model, feature_dim=model.feature_dim + 1)
    with pytest.raises(ValueError, match="checkpoint.pt"):
        Trainer(train_config(shapes, steps=2), drives, [], tmp_path, progress=False).fit()


def test_init_from_fine_tunes_a_model_file(fixture_data, tmp_path):
    """init_from starts the networks (and their EMA) from a model file's weights, also at other sizes (grid, crop:
    the networks are convolutional); other networks are a ValueError naming the field, before any step."""
    model, drives = fixture_data
    src = Trainer(train_config(model, steps=2), drives, [], tmp_path / "src", progress=False).fit()
    weights = load_model(src)[0].state_dict()
    bigger = replace(model, grid_size_px=model.grid_size_px + 8, aerial_size_px=model.aerial_size_px + 8)
    tr = Trainer(train_config(bigger, init_from=str(src)), drives, [], tmp_path / "ft", progress=False)
    assert_same_tensors(tr.model.state_dict(), weights, "fine-tuned start vs model file")
    assert_same_tensors(tr.ema.state_dict(), weights, "EMA start vs model file")
    fresh = Trainer(train_config(bigger), drives, [], tmp_path / "fresh", progress=False)
    assert not all(torch.equal(v, weights[k]) for k, v in fresh.model.state_dict().items())  # negative control
    assert np.isfinite(tr.train_step()["loss"])
    other = replace(model, feature_dim=model.feature_dim + 1)
    with pytest.raises(ValueError, match=r"init_from: .*model\.feature_dim"):
        Trainer(train_config(other, init_from=str(src)), drives, [], tmp_path / "bad", progress=False)


@pytest.mark.slow
def test_loss_goes_down(fixture_data, tmp_path):
    """Training learns on the oracle fixture: over 60 steps at lr 1e-2 the mean loss of the last 10 steps is below
    90 % of the first 10 (measured 67-79 % over 6 seed / fixture combinations; 30 steps at 3e-3 did not reliably
    decrease)."""
    model, drives = fixture_data
    cfg = train_config(
        model,
        steps=60,
        checkpoint_every=10**6,
        train_rotations=0,
        augment=AugmentConfig(shift_frac=0.3, colour_jitter=0.0),
        optim=OptimConfig(lr=1e-2, warmup_steps=1),
    )
    tr = Trainer(cfg, drives, [], tmp_path, progress=False)
    losses = [tr.train_step()["loss"] for _ in range(cfg.steps)]
    assert all(np.isfinite(losses))
    first, last = float(np.mean(losses[:10])), float(np.mean(losses[-10:]))
    assert last < 0.9 * first, f"loss {first:.4f} -> {last:.4f}"


def test_model_file(fixture_data, tmp_path):
    """fit writes model.pt (the EMA weights, loadable with load_model, info naming steps and seed), the training
    config and one log line per checkpoint."""
    model, drives = fixture_data
    cfg = train_config(model, steps=2, seed=7)
    tr = Trainer(cfg, drives, [], tmp_path, progress=False)
    path = tr.fit()
    assert path == tmp_path / "model.pt" and path.is_file()
    loaded, info = load_model(path)
    assert info["steps"] == 2 and info["seed"] == 7 and info["weights"] == "ema" and info["world_size"] == 1
    assert loaded.cfg == model
    assert_same_tensors(loaded.state_dict(), tr.ema.state_dict(), "model.pt vs EMA")
    saved = json.loads((tmp_path / "train_config.json").read_text())
    assert saved["seed"] == 7 and saved["steps"] == 2 and saved["model"]["feature_dim"] == model.feature_dim
    log = [json.loads(line) for line in (tmp_path / "train_log.jsonl").read_text().splitlines()]
    assert [e["step"] for e in log] == [1, 2]
    assert all(np.isfinite(e["loss"]) and 0.0 <= e["top1"] <= 1.0 for e in log)


def test_validate_and_ncc_registration_on_oracle(fixture_data, tmp_path):
    """validate() reports recall over the validation frames; on the oracle fixture the NCC baseline through
    evaluate_cached (crop at a prior up to 2.5 m off, search, sub-pixel peak, crop_to_world) lands within 0.5 m
    of the truth on every frame (a sign or axis error of the crop-to-world step would double the prior's error)."""
    model, drives = fixture_data
    cfg = train_config(model, val=ValConfig(every_steps=10**6, frames=3, prior_offset_m=2.0, prior_offset_deg=2.0))
    tr = Trainer(cfg, drives, drives, tmp_path, progress=False)
    summary = tr.validate()
    assert summary["frames"] == 3 and 0.0 <= summary["recall_1m"] <= 1.0 and summary["median_pos_err_m"] >= 0.0
    res = evaluate_cached(None, model, drives, 6, prior_offset_m=2.5, prior_offset_deg=3.0, seed=0, method="ncc")
    prior_err = np.linalg.norm(res.prior[:, :2] - res.truth[:, :2], axis=1)
    assert np.median(prior_err) > 1.0, "the priors must be off for the check to mean anything"
    assert (res.pos_err_m < 0.5).all(), f"NCC errors {np.round(res.pos_err_m, 3)} m, priors {np.round(prior_err, 2)} m"


def test_evaluate_cached_restores_training_mode(fixture_data):
    """evaluate_cached puts a model that was training back into training mode (it means to: was_training)."""
    model, drives = fixture_data
    net = RegistrationModel(model).train()
    evaluate_cached(net, model, drives, 1, prior_offset_m=1.0, prior_offset_deg=1.0, seed=0)
    assert net.training


def test_model_pt_holds_the_best_validation(fixture_data, tmp_path, monkeypatch):
    """With a validation every step scoring 0.5, 0.9, 0.6, 0.9 (recall_1m + recall_3m), model.pt and best_model.pt
    hold the EMA weights of step 4 (a tie goes to the later step, not step 2), last_model.pt those of the end; a
    run resumed after step 3 keeps step 2 as its best until step 4 ties it."""
    model, drives = fixture_data
    scores = {1: 0.5, 2: 0.9, 3: 0.6, 4: 0.9, 5: 0.1}

    def fake_validate(self):
        return {"frames": 1, "recall_1m": scores[self.step] / 2, "recall_3m": scores[self.step] / 2}

    monkeypatch.setattr(Trainer, "validate", fake_validate)
    cfg = train_config(model, steps=5, val=ValConfig(every_steps=1))
    snapshots = {}
    a = Trainer(cfg, drives, drives, tmp_path / "a", progress=False)
    original = Trainer.keep_if_best

    def keep_and_snapshot(self, val):
        snapshots[self.step] = {k: v.clone() for k, v in self.ema.state_dict().items()}
        return original(self, val)

    monkeypatch.setattr(Trainer, "keep_if_best", keep_and_snapshot)
    a.fit()
    assert a.best["step"] == 4
    best, info = load_model(tmp_path / "a" / "model.pt")
    assert info["steps"] == 4 and "best" in info["selected"]
    assert_same_tensors(best.state_dict(), snapshots[4], "model.pt vs EMA at step 4")
    with pytest.raises(AssertionError):
        assert_same_tensors(best.state_dict(), snapshots[5], "model.pt vs EMA at step 5")
    last, _ = load_model(tmp_path / "a" / "last_model.pt")
    assert_same_tensors(last.state_dict(), a.ema.state_dict(), "last_model.pt")
    log = [json.loads(line) for line in (tmp_path / "a" / "train_log.jsonl").read_text().splitlines()]
    assert [e["best"] for e in log] == [True, True, False, True, False]

    b = Trainer(
        train_config(model, steps=3, val=ValConfig(every_steps=1)), drives, drives, tmp_path / "b", progress=False
    )
    b.fit()
    c = Trainer(cfg, drives, drives, tmp_path / "b", progress=False)
    assert c.load_checkpoint() and c.best["step"] == 2
    c.step = 0  # fit resumes from the checkpoint again
    c.fit()
    assert c.best["step"] == 4
    resumed, _ = load_model(tmp_path / "b" / "model.pt")
    assert_same_tensors(resumed.state_dict(), best.state_dict(), "resumed model.pt")


def test_select_names_unknown_figure(fixture_data, tmp_path, monkeypatch):
    model, drives = fixture_data
    monkeypatch.setattr(Trainer, "validate", lambda self: {"frames": 1, "recall_1m": 1.0})
    cfg = train_config(model, steps=1, val=ValConfig(every_steps=1, select=["recall_2m"]))
    with pytest.raises(ValueError, match="recall_2m"):
        Trainer(cfg, drives, drives, tmp_path, progress=False).fit()


def test_collect_volumes_accumulates_like_the_loop(fixture_data):
    """With accumulation the calibration's volumes carry the earlier frames (as the loop's do): same shapes, other
    scores; without, the single frame's volume as before."""
    from dataclasses import replace

    from geoloc.train.evaluate import collect_volumes

    model_cfg, drives = fixture_data
    net = RegistrationModel(model_cfg).eval()
    cov = np.diag([1.0, 1.0, np.radians(1.0) ** 2])
    single = collect_volumes(net, model_cfg, drives, 4, cov, seed=0)
    acc = collect_volumes(net, replace(model_cfg, accumulate_s=3.0, accumulate_max_frames=2), drives, 4, cov, seed=0)
    assert single.scores.shape == acc.scores.shape
    np.testing.assert_array_equal(single.prior, acc.prior)  # the same priors: the draws come first
    later = single.frame != drives[0].frames[0]  # the first frame has nothing before it
    assert not np.allclose(single.scores[later], acc.scores[later])
