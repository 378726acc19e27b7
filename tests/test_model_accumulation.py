"""Multi-frame accumulation (geoloc.model.accumulation): the window moves earlier frames' points by the relative
odometry and keeps only the frames of its time span; the relative motion's covariance is weighted by the points
each frame gives; the model's batch path and the registrator's inference path accumulate the same grid."""

from __future__ import annotations

import math

import numpy as np
import torch

from geoloc.aerial.crop import AerialCrop
from geoloc.geometry import compose_xy_yaw, relative_xy_yaw
from geoloc.model.accumulation import FrameWindow
from geoloc.model.config import ModelConfig
from geoloc.model.lifting import lift_features
from geoloc.model.registration import PointSet, RegistrationModel, Registrator, frames_of


def test_relative_and_compose_are_inverse():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = np.array([*rng.uniform(-50, 50, 2), rng.uniform(-math.pi, math.pi)])
        b = np.array([*rng.uniform(-50, 50, 2), rng.uniform(-math.pi, math.pi)])
        np.testing.assert_allclose(compose_xy_yaw(a, relative_xy_yaw(a, b)), b, atol=1e-9)


def test_window_moves_points_into_the_current_frame():
    """A world point seen by three frames at other poses lands, moved by the window, where the current frame sees
    it; frames older than the window or beyond max_frames are left out; the relative covariance is each frame's
    growth since it, weighted by its share of the points."""
    world = np.array([[12.0, -3.0], [40.0, 7.0]])
    poses = [np.array([0.0, 0.0, 0.1]), np.array([9.0, 1.5, 0.3]), np.array([18.0, 5.0, 0.6]), np.array([26, 10, 0.8])]

    def seen_from(pose):
        rel = relative_xy_yaw(pose, np.array([0.0, 0.0, 0.0]))  # the world frame in the body frame
        return PointSet(world, torch.zeros(2, 4)).moved(rel)

    growth = [np.eye(3) * k for k in range(4)]
    win = FrameWindow(accumulate_s=2.5, max_frames=2)
    for k in range(3):
        win.push(float(k), seen_from(poses[k]), poses[k], growth[k])
    past, cov = win.past(3.0, poses[3], growth[3], n_current=2)
    assert len(past) == 2  # frames at t = 2 and 1 (0 is 3 s back)
    for p in past:
        np.testing.assert_allclose(p.xy_m, seen_from(poses[3]).xy_m, atol=1e-9)
    np.testing.assert_allclose(cov, (2 / 6) * np.eye(3) * 1 + (2 / 6) * np.eye(3) * 2, atol=1e-12)
    assert win.past(3.0, poses[3])[0] and not FrameWindow(0.0, 4).past(3.0, poses[3])[0]


def test_batch_and_inference_accumulate_the_same_grid():
    """RegistrationModel.forward with past frames in the ground dict gives the same scores as Registrator.volume
    with the same frames lifted and passed as moved point sets."""
    torch.manual_seed(0)
    cfg = ModelConfig(feature_dim=4, widths=[4, 4, 8, 8], aerial_size_px=48, grid_size_px=32, search_radius_m=4.0,
                      n_rotations=3, max_rotation_deg=2.0, mpp=0.5)  # fmt: skip
    model = RegistrationModel(cfg).eval()
    rng = np.random.default_rng(1)

    def frame(n):
        def uniform(lo, hi, shape):
            return torch.from_numpy(rng.uniform(lo, hi, shape).astype(np.float32))

        seen = torch.ones(1, n, dtype=torch.bool)
        return {"images": [torch.rand(3, 16, 24)], "grid_uv": uniform(-1, 1, (1, n, 2)), "seen": seen,
                "xy": uniform(-7, 7, (n, 2)), "intensity": torch.rand(n)}  # fmt: skip

    g = {**frame(300), "past": [frame(200), frame(250)]}
    aerial, valid = torch.rand(1, 3, 48, 48), torch.ones(1, 48, 48, dtype=torch.bool)
    img = (aerial[0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    crop = AerialCrop(img, np.ones((48, 48), bool), 0.5, 0.0, 0.0, 0.0)
    aerial_q = torch.from_numpy(img.astype(np.float32)).permute(2, 0, 1)[None] / 255.0  # what the crop holds
    rot = cfg.rotations_deg()
    with torch.inference_mode():
        reg = Registrator(model, cfg)
        sets = []
        for f in frames_of(g):
            vals = lift_features(model.ground_feature_maps(f["images"]), f["grid_uv"], f["seen"])
            sets.append(PointSet(f["xy"].double().numpy(), vals))
        vol = model(aerial_q, valid, [g], rot, cfg.search_px, cfg.alpha)
        vol2 = reg.volume_of_points(PointSet.concat(sets), crop)
    torch.testing.assert_close(vol.scores, vol2.scores, atol=1e-5, rtol=0)


def test_window_indices():
    """The frames before frame i within the window, newest first, at most max_frames; none when off."""
    from geoloc.model.accumulation import window_indices

    t_s = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.5])
    assert window_indices(t_s, 5, 4.0, 10) == [4, 3, 2]  # 5.5 - 1.0 = 4.5 s is outside
    assert window_indices(t_s, 5, 4.0, 2) == [4, 3]
    assert window_indices(t_s, 4, 4.0, 10) == [3, 2, 1, 0]  # exactly 4 s is inside
    assert window_indices(t_s, 0, 4.0, 10) == []
    assert window_indices(t_s, 5, 0.0, 10) == [] and window_indices(t_s, 5, 4.0, 0) == []
