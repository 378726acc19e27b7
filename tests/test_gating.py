import numpy as np

from geoloc.estimation.gating import innovation, innovations, mahalanobis2, mahalanobis2_many
from geoloc.types import PoseMeasurement


def _spd(rng, d):
    A = rng.normal(size=(d, d))
    return A @ A.T + np.eye(d) * 0.1


def test_the_batched_distances_equal_one_measurement_at_a_time_across_the_yaw_seam():
    """mahalanobis2_many (batch smoothing's down-weighted test) against mahalanobis2 (the gates), with yaw and
    without; yaws on both sides of +-pi, so an unwrapped difference would be about 2 pi off."""
    rng = np.random.default_rng(2)
    for d in (3, 2):
        ms, states, covs = [], [], []
        for _ in range(12):
            state = np.array([*rng.normal(size=2) * 10, np.pi - 0.05])
            yaw = -np.pi + 0.05 if d == 3 else None
            ms.append(PoseMeasurement(0.0, state[:2] + rng.normal(size=2), yaw, _spd(rng, d)))
            states.append(state)
            covs.append(_spd(rng, d))
        z = np.stack([m.z for m in ms])
        got = mahalanobis2_many(z, np.stack(states), np.stack(covs))
        want = [mahalanobis2(m, s, c) for m, s, c in zip(ms, states, covs, strict=True)]
        np.testing.assert_allclose(got, want, rtol=1e-12)
        if d == 3:
            assert np.all(np.abs(innovations(z, np.stack(states))[:, 2]) < 0.2)
            np.testing.assert_allclose(innovation(ms[0], states[0])[2], 0.1, atol=1e-12)
