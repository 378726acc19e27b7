"""The GTSAM estimators' entries in the estimator registry (geoloc.estimation.registry; entry point
``geoloc.estimators`` in pyproject.toml): online iSAM2 and batch smoothing, both over the factor graph of
configs/estimators/graph.yaml."""

from __future__ import annotations

from factors.config import BatchEstimatorConfig, Isam2EstimatorConfig
from geoloc.estimation.registry import EstimatorSpec, get_spec

__all__ = ["SPECS"]

#: the factor graph both read, as their ``graph:`` section, before their own file
GRAPH_SECTION = {"graph": "estimators/graph.yaml"}


def _isam2(cfg, T_body_imu, configs):
    from factors.isam2 import Isam2Estimator

    return Isam2Estimator(cfg, T_body_imu)


def _batch(cfg, T_body_imu, configs):
    from factors.batch import BatchSmoother

    ekf = get_spec("ekf")
    ekf_cfg = configs.get("ekf", ekf.schema())  # the run's EKF config: its profile and overrides

    return BatchSmoother(cfg, T_body_imu, initializer=lambda: ekf.build(ekf_cfg, T_body_imu, configs))


SPECS = (
    EstimatorSpec(
        name="isam2",
        schema=Isam2EstimatorConfig,
        config_file="estimators/isam2.yaml",
        build=_isam2,
        rows=(("isam2_online", "causal"), ("isam2_smoothed", "final")),
        shared_sections=GRAPH_SECTION,
        smooths=True,
        order=20,
        description="online fixed-lag iSAM2 over IMU preintegration and registration factors",
    ),
    EstimatorSpec(
        name="batch",
        schema=BatchEstimatorConfig,
        config_file="estimators/batch.yaml",
        build=_batch,
        rows=(("batch", "final"),),
        shared_sections=GRAPH_SECTION,
        uses=("ekf",),
        causal=False,
        smooths=True,
        order=30,
        description="Levenberg-Marquardt smoothing of the full drive",
    ),
)
