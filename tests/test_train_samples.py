"""Training samples (geoloc.train.samples) on the oracle fixture: the positive hypothesis is where the aerial crop
and the lidar-lifted colours really agree, under every augmentation; rotation subsets; the cell sampler; colour
jitter."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import torch
from train_fixtures import make_fixture

from geoloc.geo import GeoAnchor
from geoloc.model.config import ModelConfig
from geoloc.model.ncc import ncc_volume
from geoloc.train.cache import CachedDrive
from geoloc.train.samples import AugmentConfig, Sample, SampleMaker, colour_jitter
from geoloc.train.trainer import cell_sampler

SEEDS = range(5)


@pytest.fixture(scope="module")
def fixture_data(tmp_path_factory) -> tuple[ModelConfig, list[CachedDrive]]:
    torch.set_num_threads(1)
    return make_fixture(tmp_path_factory.mktemp("train_fixture"), n_frames=6, seed=0)


def _argmax_offset(maker: SampleMaker, sample: Sample, rotations_deg: np.ndarray, cfg: ModelConfig) -> np.ndarray:
    """|(r, dv, du)| of the NCC argmax over valid hypotheses minus the sample's positive, in indices."""
    vol = ncc_volume(
        sample.aerial[None], sample.aerial_valid[None], [sample.ground], rotations_deg, cfg, maker.search_px, alpha=0.3
    )
    scores = vol.scores[0].masked_fill(~vol.valid[0], -2.0)
    assert bool(vol.valid[0].reshape(-1)[sample.positive]), "the positive must be a valid hypothesis"
    best = np.array(np.unravel_index(int(scores.argmax()), scores.shape))
    pos = np.array(np.unravel_index(sample.positive, scores.shape))
    return np.abs(best - pos)


def _check_offsets(offsets: list[np.ndarray], what: str) -> None:
    """The tolerance of the NCC argmax against the positive.

    Every draw: the translation exact and the rotation within one index; at least 90 % of the draws exact in all
    three. With this fixture the correct code gets 29 or 30 of the 30 draws of a setting exact (the rare miss is
    one rotation index: 1.4 degrees turn the grid's corners by under half a pixel, within the splatting's
    quantisation). Each of these bugs, planted in SampleMaker.make, fails the check in every setting it touches
    (measured; draws exact of 30, draws within the tolerance): the sign of the hypothesis rotation in the crop
    heading (8, 9: only draws of the 0-degree hypothesis pass); the sign of the scene rotation beta on the points
    (1, 2 with rotate on); on a flip, mirroring x instead of y (12-14), not negating du (13-16) or not mirroring
    the rotation index (16-20, 16-21); a half-pixel offset of the crop centre along v or u (10-13, 11-15: the true
    peak falls between two shifts); the sign of dv, or dv and du swapped (2, 2).
    """
    d = np.stack(offsets)
    assert (d[:, 1:] == 0).all(), (
        f"{what}: NCC peak off the positive's translation in {int((d[:, 1:] != 0).any(1).sum())}"
    )
    assert (d[:, 0] <= 1).all(), f"{what}: NCC peak more than one rotation index off: {d[d[:, 0] > 1].tolist()}"
    exact = int((d == 0).all(axis=1).sum())
    assert exact >= 0.9 * len(d), f"{what}: NCC peak exactly on the positive in only {exact} of {len(d)} draws"


@pytest.mark.parametrize(("rotate", "flip"), list(itertools.product([False, True], repeat=2)))
def test_positive_is_ncc_argmax(fixture_data, rotate: bool, flip: bool):
    """The positive hypothesis of a sample is where the oracle's lifted colours match the aerial crop (the NCC
    argmax), with and without the scene rotation and the mirror: guards the crop placement, heading and the
    augmentations' geometry."""
    cfg, drives = fixture_data
    rot = cfg.rotations_deg()
    maker = SampleMaker(cfg, AugmentConfig(shift_frac=0.3, rotate=rotate, flip=flip, colour_jitter=0.0), rot)
    assert maker.search_px == int(0.3 * cfg.aerial_size_px)
    offsets, shifts = [], set()
    for seed in SEEDS:
        for i in range(len(drives[0].frames)):
            s = maker.make(drives[0], i, np.random.default_rng([seed, i]))
            side = 2 * maker.search_px + 1
            dv, du = s.shift_px
            assert s.positive == (s.rotation_index * side + dv + maker.search_px) * side + du + maker.search_px
            assert bool(s.aerial_valid.all()), "the fixture keeps every crop inside the texture"
            shifts.add((dv, du))
            offsets.append(_argmax_offset(maker, s, rot, cfg))
    assert len(shifts) > len(offsets) // 2, "the shifts must vary"
    _check_offsets(offsets, f"rotate={rotate} flip={flip}")


def test_accumulated_frames_land_on_the_positive(fixture_data):
    """With accumulation every earlier frame of the window is moved into the frame's body frame by the relative
    ground truth and turned and mirrored with it: the oracle colours of all of them still peak exactly at the
    positive (rotate and flip on; each frame's colours are right only at its own true pose, so a wrong relative
    motion smears the peak off). Fewer frames for some samples, none past the window."""
    from dataclasses import replace

    cfg0, drives = fixture_data
    cfg = replace(cfg0, accumulate_s=1.0, accumulate_max_frames=4)  # frames 0.5 s apart: two earlier ones
    rot = cfg.rotations_deg()
    aug = AugmentConfig(shift_frac=0.3, colour_jitter=0.0, accumulate_keep=1.0, accumulate_noise_m_per_s=0.0,
                        accumulate_noise_deg_per_s=0.0)  # fmt: skip
    maker = SampleMaker(cfg, aug, rot)
    offsets = []
    for seed in SEEDS:
        for i in range(len(drives[0].frames)):
            s = maker.make(drives[0], i, np.random.default_rng([seed, i]))
            assert len(s.ground.get("past", [])) == min(i, 2)
            if i >= 2:
                offsets.append(_argmax_offset(maker, s, rot, cfg))
    _check_offsets(offsets, "accumulated")
    fewer = SampleMaker(cfg, replace(aug, accumulate_keep=0.0), rot)
    counts = {len(fewer.make(drives[0], 5, np.random.default_rng(k)).ground.get("past", [])) for k in range(30)}
    assert counts == {0, 1}, counts


def test_rotation_subset_symmetric(fixture_data):
    """rotation_subset: n indices (all for n <= 0 or n >= R), increasing, symmetric about 0 (so every index's
    mirror is in it, as the flip needs), the 0-degree hypothesis exactly when n is odd; same for an even R."""
    cfg, _ = fixture_data
    for n_rot in (cfg.n_rotations, 6):
        rot = ModelConfig(n_rotations=n_rot, max_rotation_deg=4.0).rotations_deg()
        maker = SampleMaker(cfg, AugmentConfig(), rot)
        R = len(rot)
        for n in range(-1, R + 2):
            if R % 2 == 0 and n % 2 == 1 and 0 < n < R:
                continue  # no symmetric subset of odd size without a 0-degree hypothesis
            for seed in range(6):
                sub = maker.rotation_subset(n, np.random.default_rng(seed))
                assert len(sub) == (R if n <= 0 or n >= R else n), (R, n, sub)
                assert sub.dtype.kind == "i" and (np.diff(sub) > 0).all() and sub.min() >= 0 and sub.max() < R
                np.testing.assert_array_equal(sub[::-1], R - 1 - sub)  # index mirror: R-1-i holds -rot[i]
                np.testing.assert_allclose(rot[sub], -rot[sub][::-1], atol=1e-12)
                if R % 2:
                    assert ((R // 2) in sub) == (n % 2 == 1 or n <= 0 or n >= R)
        draws = {tuple(maker.rotation_subset(2, np.random.default_rng(s))) for s in range(20)}
        assert len(draws) > 1, "the subset must be drawn, not fixed"


def test_rotation_subset_positive_is_ncc_argmax(fixture_data):
    """With a rotation subset the positive indexes the volume over the subset, its mirror is in the subset, and
    it still lands on the NCC argmax (rotate and flip on)."""
    cfg, drives = fixture_data
    rot = cfg.rotations_deg()
    maker = SampleMaker(cfg, AugmentConfig(shift_frac=0.3, rotate=True, flip=True, colour_jitter=0.0), rot)
    offsets = []
    for n in (2, 3):
        for seed in SEEDS:
            rng = np.random.default_rng([seed, n])
            sub = maker.rotation_subset(n, rng)
            assert len(sub) == n
            for i in range(0, len(drives[0].frames), 2):
                s = maker.make(drives[0], i, rng, sub)
                assert 0 <= s.rotation_index < len(sub)
                assert sub[len(sub) - 1 - s.rotation_index] == len(rot) - 1 - sub[s.rotation_index]
                offsets.append(_argmax_offset(maker, s, rot[sub], cfg))
    _check_offsets(offsets, "rotation subset")


def _synthetic_drive(name: str, xy: np.ndarray) -> CachedDrive:
    n = len(xy)
    xy_yaw = np.column_stack([xy, np.zeros(n)]) if n else np.zeros((0, 3))
    return CachedDrive(
        Path("/nonexistent") / name, name, Path("/nonexistent/tiles"), GeoAnchor(49.0, 8.4),
        np.arange(n, dtype=np.int64) * 10, np.arange(n, dtype=np.float64), xy_yaw,
    )  # fmt: skip


def test_cell_sampler_partitions_frames():
    """cell_sampler: cells are disjoint, cover every frame of every drive exactly once, and each cell's frames lie in
    one square of the cell edge (negative coordinates and frames on cell borders included)."""
    rng = np.random.default_rng(3)
    cell_m = 75.0
    xy_a = np.vstack([rng.uniform(-220, 310, (200, 2)), [[0.0, 0.0], [75.0, -75.0], [-75.0, 150.0], [-1e-9, 74.999]]])
    xy_b = rng.uniform(1000, 1100, (30, 2))
    drives = [_synthetic_drive("a", xy_a), _synthetic_drive("empty", np.zeros((0, 2))), _synthetic_drive("b", xy_b)]
    cells = cell_sampler(drives, cell_m)
    assert all(len(frames) > 0 for _, frames in cells)
    for d, drive in enumerate(drives):
        mine = [frames for dd, frames in cells if dd == d]
        all_frames = np.concatenate(mine) if mine else np.zeros(0, np.int64)
        np.testing.assert_array_equal(np.sort(all_frames), np.arange(len(drive.frames)))  # each frame once
        squares = []
        for frames in mine:
            xy = drive.xy_yaw[frames, :2]
            lo = np.floor(xy / cell_m)
            assert (lo == lo[0]).all(), "a cell's frames must lie in one square"
            assert (xy >= lo[0] * cell_m).all() and (xy < (lo[0] + 1) * cell_m).all()
            squares.append(tuple(lo[0]))
        assert len(set(squares)) == len(squares), "one cell per square"
    assert sum(1 for d, _ in cells if d == 1) == 0


def test_colour_jitter():
    """colour_jitter: strength 0 is the identity; a positive strength keeps uint8 RGB of the same shape, changes
    the image, and is a function of the generator's draws."""
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (9, 11, 3), dtype=np.uint8)
    np.testing.assert_array_equal(colour_jitter(img, 0.0, np.random.default_rng(1)), img)
    for seed in range(5):
        out = colour_jitter(img, 0.3, np.random.default_rng(seed))
        assert out.dtype == np.uint8 and out.shape == img.shape
        assert not np.array_equal(out, img)
        np.testing.assert_array_equal(out, colour_jitter(img, 0.3, np.random.default_rng(seed)))
        # a jitter is a smooth colour transform, not noise: it keeps the image's structure
        assert np.corrcoef(out.reshape(-1).astype(float), img.reshape(-1).astype(float))[0, 1] > 0.8
    # clipped, not wrapped: along a grey ramp every channel stays non-decreasing (the jitter's gains keep the order
    # for strength <= 0.5), which a value pushed past 255 and wrapped to a small one would break
    ramp = np.repeat(np.arange(256, dtype=np.uint8)[None, :, None], 3, axis=2)
    saturated = 0
    for seed in range(10):
        out = colour_jitter(ramp, 0.5, np.random.default_rng(seed))
        assert (np.diff(out[0].astype(int), axis=0) >= 0).all(), f"seed {seed}: jitter wrapped around"
        saturated += int((out == 255).any())
    assert saturated > 0, "some draw must brighten the ramp past 255 (else the check above proves nothing)"
