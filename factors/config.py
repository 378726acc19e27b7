"""Config schemas of the GTSAM estimators (loaded by ``geoloc.config.load_config``; YAML in configs/estimators/).

IMU white noise is given as continuous-time densities, as GTSAM's preintegration expects them: accelerometer
(m/s^2)/sqrt(Hz), gyroscope (rad/s)/sqrt(Hz), bias random walks (m/s^2)/sqrt(s) and (rad/s)/sqrt(s) (names as in
docs/CONVENTIONS.md, "Units and names").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

__all__ = [
    "ImuPreintegrationConfig",
    "InitialPriorConfig",
    "MeasurementFactorConfig",
    "ConstraintConfig",
    "GraphConfig",
    "Isam2Config",
    "BatchConfig",
    "Isam2EstimatorConfig",
    "BatchEstimatorConfig",
]


@dataclass
class ImuPreintegrationConfig:
    """IMU noise as the estimator assumes it (defaults: 3x the KITTI OXTS RT3003 white-noise figures of gtsam's
    example data and 6x and 3.4x its bias random walks, so that IMUs noisier than their datasheet are still
    tracked; docs/estimators.md).

    Attributes:
        accel_noise_density_mps2_rthz: accelerometer white-noise density, (m/s^2)/sqrt(Hz).
        gyro_noise_density_radps_rthz: gyroscope white-noise density, (rad/s)/sqrt(Hz).
        accel_bias_rw_mps2_rts: accelerometer bias random walk, (m/s^2)/sqrt(s).
        gyro_bias_rw_radps_rts: gyroscope bias random walk, (rad/s)/sqrt(s).
        integration_noise_density_mps_rthz: GTSAM's integration uncertainty, (m/s)/sqrt(Hz): white noise on the
            velocity integrated into position; its square is ``setIntegrationCovariance``, which GTSAM multiplies
            by dt into the position covariance (so the position error grows as this figure times sqrt(t)).
        gravity_mps2: magnitude of gravity; the world frame is z up (``MakeSharedU``).
        max_gap_s: a gap between IMU samples longer than this is logged (and bridged by holding the last sample).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "accel_noise_density_mps2_rthz": ">0",
        "gyro_noise_density_radps_rthz": ">0",
        "accel_bias_rw_mps2_rts": ">0",
        "gyro_bias_rw_radps_rts": ">0",
        "integration_noise_density_mps_rthz": ">0",
        "gravity_mps2": ">0",
        "max_gap_s": ">=0",
    }

    accel_noise_density_mps2_rthz: float = 0.03
    gyro_noise_density_radps_rthz: float = 5.25e-4
    accel_bias_rw_mps2_rts: float = 1.0e-3
    gyro_bias_rw_radps_rts: float = 1.0e-5
    integration_noise_density_mps_rthz: float = 1e-4
    gravity_mps2: float = 9.81
    max_gap_s: float = 0.5


@dataclass
class InitialPriorConfig:
    """Priors on the first state beyond what ``InitialState`` gives (its x, y, yaw covariance and velocity sigma).

    Attributes:
        z_sigma_m: sigma of the initial height.
        roll_pitch_sigma_rad: sigma of the initial roll and pitch (about 0 when nothing is known).
        accel_bias_sigma_mps2: sigma of the initial accelerometer bias (around 0).
        gyro_bias_sigma_radps: sigma of the initial gyroscope bias (around 0).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "z_sigma_m": ">0",
        "roll_pitch_sigma_rad": ">0",
        "accel_bias_sigma_mps2": ">0",
        "gyro_bias_sigma_radps": ">0",
    }

    z_sigma_m: float = 1.0
    roll_pitch_sigma_rad: float = 0.05
    accel_bias_sigma_mps2: float = 0.1
    gyro_bias_sigma_radps: float = 5e-3


@dataclass
class MeasurementFactorConfig:
    """The registration (pose measurement) factor.

    Attributes:
        robust: ``none``, ``huber`` or ``cauchy`` (an M-estimator around the Gaussian, noiseModel.Robust).
        robust_k: the M-estimator's threshold in whitened units (sigmas).
        loose_sigma: sigma of the unmeasured directions (roll, pitch in rad; z in m) in the factor's tangent space.
        cov_scale: every measurement covariance is multiplied by this (a tuning knob for miscalibrated sources).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "robust_k": ">0",
        "loose_sigma": ">0",
        "cov_scale": ">0",
    }

    robust: str = "cauchy"
    robust_k: float = 3.0
    loose_sigma: float = 1e3
    cov_scale: float = 1.0


@dataclass
class MotionFactorConfig:
    """The relative-motion (lidar odometry) factor.

    Attributes:
        robust: ``none``, ``huber`` or ``cauchy`` around the motion's Gaussian: a scan pair that both GICP starts
            matched wrongly (a moving vehicle, a repeated facade) is down-weighted, as the EKF's gate rejects it.
        robust_k: the M-estimator's threshold in whitened units (sigmas).
    """

    RANGES: ClassVar[dict[str, str]] = {"robust_k": ">0"}

    robust: str = "huber"
    robust_k: float = 3.0


@dataclass
class ConstraintConfig:
    """Weak constraints for what a 2-D measurement does not observe, and the optional non-holonomic constraint.

    Attributes:
        z_sigma_m: per-epoch prior keeping the height near the initial height (0 disables it).
        roll_pitch_sigma_rad: per-epoch prior keeping the body z axis near world up (0 disables it).
        nonholonomic: add the no-sideways/no-vertical body motion constraint at every epoch.
        nonholonomic_form: ``chord`` (a ``BetweenFactorPose3`` between consecutive poses: the translation runs
            along the chord that bisects the relative rotation, in the poses' own frames) or ``velocity`` (a prior
            on the world velocity across the *predicted* heading, frozen when made; batch refreezes it).
        lateral_sigma_mps: sigma of the sideways body velocity.
        vertical_sigma_mps: sigma of the vertical body velocity.
        correlation_s: None (default): each chord's sigma is the velocity sigma times the epoch interval, as if
            every epoch's violation were independent. A number: the chord form's correlation time, how long a
            violation lasts (the body pitching for the seconds it brakes, sideslip through a bend), and the
            sigma is the velocity sigma times ``sqrt(2 * correlation_s * dt)``: the same information per second
            of driving at any epoch rate. Measured (README, "What moves the causal estimators on rural roads"):
            2 s helps online iSAM2 on rural development drives where the simulated body pitches as it brakes,
            and costs 20-25 % on the robustness matrix, whose bodies never pitch; so it is not the default.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "z_sigma_m": ">=0",
        "roll_pitch_sigma_rad": ">=0",
        "lateral_sigma_mps": ">0",
        "vertical_sigma_mps": ">0",
        "correlation_s": ">0",
    }

    z_sigma_m: float = 5.0
    roll_pitch_sigma_rad: float = 0.1
    nonholonomic: bool = True
    nonholonomic_form: str = "chord"
    lateral_sigma_mps: float = 0.1
    vertical_sigma_mps: float = 0.1
    correlation_s: float | None = None


@dataclass
class GraphConfig:
    """Everything that defines the factor graph (shared by online iSAM2 and batch smoothing)."""

    imu: ImuPreintegrationConfig = field(default_factory=ImuPreintegrationConfig)
    prior: InitialPriorConfig = field(default_factory=InitialPriorConfig)
    measurement: MeasurementFactorConfig = field(default_factory=MeasurementFactorConfig)
    motion: MotionFactorConfig = field(default_factory=MotionFactorConfig)
    constraints: ConstraintConfig = field(default_factory=ConstraintConfig)


@dataclass
class Isam2Config:
    """The online smoother.

    Attributes:
        lag_s: fixed-lag window (states older than this are marginalised out); 0 keeps every state (full iSAM2,
            whose per-update cost grows with the drive).
        relinearize_threshold: ISAM2Params.relinearizeThreshold.
        relinearize_skip: ISAM2Params.relinearizeSkip: relinearization is checked every this many updates (10,
            GTSAM's default: the same tracks as every update on the development drives, 3.4x less time per update
            on the KITTI logs).
        extra_updates: extra ``update()`` calls per epoch (more relinearisation, more cost).
        factorization: ``QR`` (robust to the wide range of information, from loose sigmas to the tight bias
            random walk) or ``CHOLESKY`` (faster, trips gtsam 4.3's conditioning check more easily).
        causal_covariance: compute the marginal covariance of each new state (needed by registration).
        smoothed_covariance: compute the marginal of each state as it leaves the window (about 3 ms each on a
            500-state window); otherwise it keeps its causal covariance.
        fallback_cov_inflation: on an IndeterminantLinearSystem, the smoother is re-seeded from the last good
            estimate with its covariance multiplied by this.
        gate: leave out measurements whose Mahalanobis distance to the predicted state (its marginal plus the
            measurement's covariance) exceeds the chi-square quantile ``gate_probability`` (3 dof with yaw, 2
            without); the accepted ones enter as Gaussian factors (the gate replaces the graph's kernel online).
            Off: every measurement enters with the graph's kernel.
        gate_probability: that quantile's probability.
        reset_after_s: when the gate rejects a measurement and none was accepted for longer than this, the
            measurements are accepted until they have passed the gate for ``recovered_after_s``: a smoother lost
            beyond its own gate recovers, as the EKF does. 0 disables.
        recovered_after_s: see ``reset_after_s``.
        reseed_yaw_sigma_deg: the heading's sigma of a re-seeded state when its measurement has no yaw.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "lag_s": ">=0",
        "relinearize_threshold": ">=0",
        "relinearize_skip": ">=1",
        "extra_updates": ">=0",
        "fallback_cov_inflation": ">0",
        "gate_probability": "(0, 1)",
        "reset_after_s": ">=0",
        "recovered_after_s": ">=0",
        "reseed_yaw_sigma_deg": ">0",
    }

    lag_s: float = 5.0
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 10
    extra_updates: int = 0
    factorization: str = "QR"
    causal_covariance: bool = True
    smoothed_covariance: bool = False
    fallback_cov_inflation: float = 4.0
    gate: bool = True
    gate_probability: float = 0.9999
    reset_after_s: float = 5.0
    recovered_after_s: float = 1.0
    reseed_yaw_sigma_deg: float = 5.0


@dataclass
class BatchConfig:
    """Levenberg-Marquardt over the full drive.

    Attributes:
        max_iterations: LM iterations.
        relative_error_tol: LM stopping criterion.
        covariance: compute marginal covariances of every pose (Marginals; the slow part on long drives).
        relinearize_passes: rebuild the factors that are frozen where they are made around the solution and
            solve again this many times: the measurement factors' unmeasured height and attitude (taken from the
            initial guess, whose IMU-integrated height drifts; through a pitched pose that leaks into x and y) and
            the ``velocity`` form's non-holonomic directions. 0 by default: from the levelled start a pass changes
            the solution by under 1 mm (10,001 poses); the ``velocity`` form wants 1.
        initialization: where LM starts: ``gated_ekf`` (the IMU prediction moved to the state of an EKF run
            alongside, whose chi-square gate keeps outliers out of the start: docs/estimators.md), or
            ``measurements`` (the IMU prediction moved to every measurement, outliers included).
        optimizer: ``lm`` (Levenberg-Marquardt with the graph's kernel) or ``gnc`` (graduated non-convexity first,
            which needs no good start: docs/estimators.md, "Robustness").
        gnc_outlier_weight: with ``gnc``, a measurement whose final weight is below this is an outlier (left out
            of the later passes and reported).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "max_iterations": ">=1",
        "relative_error_tol": ">=0",
        "relinearize_passes": ">=0",
        "gnc_outlier_weight": "(0, 1)",
    }

    max_iterations: int = 100
    relative_error_tol: float = 1e-5
    covariance: bool = True
    relinearize_passes: int = 0
    initialization: str = "gated_ekf"
    optimizer: str = "lm"
    gnc_outlier_weight: float = 0.5


@dataclass
class Isam2EstimatorConfig:
    """configs/estimators/isam2.yaml."""

    graph: GraphConfig = field(default_factory=GraphConfig)
    isam2: Isam2Config = field(default_factory=Isam2Config)


@dataclass
class BatchEstimatorConfig:
    """configs/estimators/batch.yaml."""

    graph: GraphConfig = field(default_factory=GraphConfig)
    batch: BatchConfig = field(default_factory=BatchConfig)
