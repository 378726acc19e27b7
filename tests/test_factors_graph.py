"""The first state's priors come from InitialState and graph.prior (factors.graph.GraphBuilder.initial)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors.config import GraphConfig, InitialPriorConfig
from factors.graph import B, GraphBuilder, V, X
from factors.noise import xy_yaw_cov_of_pose_cov
from geoloc.estimation.interface import InitialState
from geoloc.geometry import T_from_xy_yaw


@pytest.mark.parametrize("velocity_known", [True, False])
def test_first_state_priors_from_config(velocity_known):
    prior = InitialPriorConfig(
        z_sigma_m=2.0, roll_pitch_sigma_rad=0.03, accel_bias_sigma_mps2=0.2, gyro_bias_sigma_radps=4e-3
    )
    builder = GraphBuilder(GraphConfig(prior=prior))
    cov_xy_yaw = np.array([[0.5, 0.2, 0.01], [0.2, 0.3, -0.02], [0.01, -0.02, 0.004]])
    T0 = T_from_xy_yaw(10.0, -4.0, 0.7, 1.5)
    v0 = np.array([3.0, 2.0, 0.0]) if velocity_known else None
    graph, values, state = builder.initial(5.0, InitialState(T0, cov_xy_yaw, v0, 0.4 if velocity_known else 10.0))
    assert state.t_s == 5.0 and builder.z_ref_m == 1.5
    np.testing.assert_allclose(values.atPose3(X(0)).matrix(), T0, atol=1e-12)
    np.testing.assert_array_equal(values.atVector(V(0)), np.zeros(3) if v0 is None else v0)

    marginals = gtsam.Marginals(graph, values)
    np.testing.assert_allclose(
        marginals.marginalCovariance(B(0)), np.diag([0.2**2] * 3 + [4e-3**2] * 3), rtol=1e-9, atol=1e-15
    )
    vel_sigma = 0.4 if velocity_known else 10.0
    np.testing.assert_allclose(marginals.marginalCovariance(V(0)), np.eye(3) * vel_sigma**2, rtol=1e-9)
    cov_pose = marginals.marginalCovariance(X(0))  # tangent space [rot, trans] in the body frame
    np.testing.assert_allclose(xy_yaw_cov_of_pose_cov(cov_pose, T0[:3, :3]), cov_xy_yaw, rtol=1e-6, atol=1e-12)
    # level pose: body z is world z; roll and pitch have the configured (isotropic) sigma
    np.testing.assert_allclose(cov_pose[5, 5], 2.0**2, rtol=1e-6)
    np.testing.assert_allclose(cov_pose[:2, :2], np.eye(2) * 0.03**2, rtol=1e-6, atol=1e-12)
