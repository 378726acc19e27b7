"""The paper's EKF: constant turn-rate and acceleration (CTRA) motion driven by the IMU's yaw rate and forward
acceleration, updated by planar pose measurements (z, R) behind a Mahalanobis gate. Equations: docs/ekf.md.

State ``x = (x_m, y_m, yaw_rad, v_mps, b_w_radps, b_a_mps2)``: planar position and heading of the body, forward
speed, and the biases of the two IMU inputs. Inputs per IMU interval of length ``T`` (zero-order hold of the
sample at its start): ``w = w_z - b_w`` and ``a = a_x - b_a``, where ``w_z`` is the z component of the gyroscope
rotated into the body frame and ``a_x`` the x component of the specific force rotated into the body frame,
gravity's leak through pitch included, as in the paper (``b_a`` absorbs its slow part). With ``tilt_from_gyro``,
the leak is removed: ``a_x = f_x - g u_x``, with ``u`` the world's up direction in the body frame, carried from the
initial pose's roll and pitch by the gyroscope (not the default: it needs a known initial tilt and gyroscopes
whose x and y biases are small, docs/ekf.md, "Gravity through pitch"). Over ``T``
(Svensson 2019, CTRA, in a form that is stable for ``w -> 0``)::

    yaw' = yaw + w T          v' = v + a T
    [x' y'] = [x y] + Rot(yaw) (v T f1(w T) + a T^2 f2(w T))          (complex notation, f_k(phi) below)
    f1(phi) = int_0^1 e^{i phi u} du,  f2(phi) = int_0^1 u e^{i phi u} du,  f3(phi) = int_0^1 u^2 e^{i phi u} du

IMU-only dead reckoning (``imu_only``) is the same filter fed no measurements (:class:`ImuOnlyEkf`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from geoloc.estimation import ctra_kernel
from geoloc.estimation.gating import chi2_quantile, position_sigma_m
from geoloc.estimation.interface import Estimator, InitialState, PendingMotion, StateEstimate, Trajectory
from geoloc.estimation.registry import EstimatorSpec
from geoloc.geometry import T_from_xy_yaw, wrap_angle_rad, yaw_of_R
from geoloc.types import ImuSamples, PoseMeasurement, RelativeMotion

__all__ = ["EkfConfig", "EkfEstimator", "ImuOnlyEkf", "ctra_step", "chi2_quantile", "STATE_NAMES", "SPECS"]

log = logging.getLogger(__name__)

STATE_NAMES = ("x_m", "y_m", "yaw_rad", "v_mps", "gyro_bias_radps", "accel_bias_mps2")
_N = 6


@dataclass(frozen=True)
class EkfConfig:
    """EKF settings (configs/estimators/ekf.yaml). Noise densities are continuous-time, as in docs/ekf.md.

    Attributes:
        gyro_noise_density_radps_rthz: yaw-rate input noise, (rad/s)/sqrt(Hz); above the sensor's own figure, since
            the model ignores the roll and pitch rates.
        accel_noise_density_mps2_rthz: forward-acceleration input noise, (m/s^2)/sqrt(Hz); above the sensor's own
            figure, since the model ignores the lever arm (and, without ``tilt_from_gyro``, gravity's leak).
        gyro_bias_rw_radps_rts: yaw-rate bias random walk, (rad/s)/sqrt(s).
        accel_bias_rw_mps2_rts: forward-acceleration bias random walk, (m/s^2)/sqrt(s).
        position_rw_m_rts: unmodelled motion (side slip), m/sqrt(s), on x and y.
        speed_rw_mps_rts: unmodelled speed change, (m/s)/sqrt(s).
        yaw_rw_rad_rts: unmodelled heading change, rad/sqrt(s).
        gyro_bias_sigma_radps: initial sigma of the yaw-rate bias (0 with zero random walk: bias not estimated).
        accel_bias_sigma_mps2: initial sigma of the forward-acceleration bias.
        gate: reject measurements whose Mahalanobis distance exceeds the chi-square quantile.
        gate_probability: that quantile's probability (per degrees of freedom: 3 for x, y, yaw; 2 for x, y).
        reset_after_s: a measurement rejected when none was accepted for longer than this re-initialises
            position (and yaw) from itself, covariance R: a filter lost beyond its own gate recovers. 0 disables.
        reset_max_sigma_m: only accepted measurements that measure the position in every direction to this sigma
            (m) restart ``reset_after_s``'s clock; None (default): every accepted measurement. Registrations along
            a uniform road measure only across it (a sigma of hundreds of metres along it): accepted, they keep a
            filter that is metres off along the road from ever resetting.
        max_gap_s: an IMU sample's input is held for at most this long; beyond it (an IMU gap) the filter
            bridges with zero inputs (constant speed and heading) and the gap noise densities below
            (docs/ekf.md, "Gaps").
        gap_yaw_rate_density_radps_rthz: yaw-rate input noise while bridging, (rad/s)/sqrt(Hz).
        gap_accel_density_mps2_rthz: acceleration input noise while bridging, (m/s^2)/sqrt(Hz).
        allow_reverse: let the speed go below zero. Off (forward driving): once the speed is known to 1 m/s
            (sigma), it is projected onto v >= 0 after each prediction, so that a car braking to a stop while no
            measurement comes does not drift backwards on the integrated deceleration's error (measured: 16 m
            over a 30 s outage with a stop). An unknown initial speed is left alone.
        tilt_from_gyro: remove gravity from the forward acceleration with the body's tilt, carried from the
            initial pose by the gyroscope (a nose 0.3 deg down on braking reads as 0.05 m/s^2 of acceleration;
            a grade of 2 % as 0.2 m/s^2). A tilt wrong at the start (or drifting with the gyroscope's x and y
            biases, which are not estimated) stays fixed in the world and turns with the heading into the forward
            channel faster than ``b_a`` follows: on the real KITTI logs (a level start, gyro y bias about 1e-3
            rad/s) it ruins the filter. False (default): the paper's.
        tilt_level_time_s: the carried tilt decays towards the level with this time constant, which bounds the
            gyroscope's angle random walk (and forgets a wrong start) at the cost of a long grade's leak coming
            back over it. None: no decay.
        gravity_mps2: magnitude of gravity (as configs/estimators/graph.yaml's ``imu.gravity_mps2``).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "gyro_noise_density_radps_rthz": ">0",
        "accel_noise_density_mps2_rthz": ">0",
        "gyro_bias_rw_radps_rts": ">=0",
        "accel_bias_rw_mps2_rts": ">=0",
        "position_rw_m_rts": ">=0",
        "speed_rw_mps_rts": ">=0",
        "yaw_rw_rad_rts": ">=0",
        "gyro_bias_sigma_radps": ">=0",
        "accel_bias_sigma_mps2": ">=0",
        "gate_probability": "(0, 1)",
        "reset_after_s": ">=0",
        "reset_max_sigma_m": ">0",
        "max_gap_s": ">=0",
        "gap_yaw_rate_density_radps_rthz": ">0",
        "gap_accel_density_mps2_rthz": ">0",
        "tilt_level_time_s": ">0",
        "gravity_mps2": ">0",
    }

    gyro_noise_density_radps_rthz: float = 1.0e-2
    accel_noise_density_mps2_rthz: float = 0.1
    gyro_bias_rw_radps_rts: float = 1.0e-5
    accel_bias_rw_mps2_rts: float = 1.0e-3
    position_rw_m_rts: float = 0.02
    speed_rw_mps_rts: float = 0.02
    yaw_rw_rad_rts: float = 1.0e-4
    gyro_bias_sigma_radps: float = 1.0e-3
    accel_bias_sigma_mps2: float = 0.05
    gate: bool = True
    gate_probability: float = 0.9999
    reset_after_s: float = 5.0
    reset_max_sigma_m: float | None = None
    max_gap_s: float = 0.5
    gap_yaw_rate_density_radps_rthz: float = 0.2
    gap_accel_density_mps2_rthz: float = 1.0
    allow_reverse: bool = False
    tilt_from_gyro: bool = False
    tilt_level_time_s: float | None = 300.0
    gravity_mps2: float = 9.81


# ---------------------------------------------------------------- CTRA


def ctra_step(
    state: np.ndarray, yaw_rate_radps: np.ndarray, accel_mps2: np.ndarray, dt_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CTRA propagation over consecutive intervals with piecewise-constant measured inputs.

    Args:
        state: the state at the start, shape (6,) (see :data:`STATE_NAMES`).
        yaw_rate_radps: measured body yaw rate per interval (bias not removed), shape (K,).
        accel_mps2: measured forward acceleration per interval (bias not removed), shape (K,).
        dt_s: interval lengths, shape (K,).

    Returns:
        states after each interval, shape (K, 6); the state Jacobians ``F_k = d x_{k+1} / d x_k``, shape (K, 6, 6);
        the input Jacobians ``G_k = d x_{k+1} / d (w, a)``, shape (K, 6, 2).
    """
    args = (np.ascontiguousarray(v, np.float64).reshape(-1) for v in (state, yaw_rate_radps, accel_mps2, dt_s))
    return ctra_kernel.ctra_pieces(*args)  # the compiled equations the filter runs (ctra_kernel._ctra)


# ---------------------------------------------------------------- the filter


class EkfEstimator(Estimator):
    """The CTRA EKF behind the :class:`~geoloc.estimation.interface.Estimator` interface.

    Args:
        cfg: settings; defaults when None.
        T_body_imu: IMU mounting, shape (4, 4) (only its rotation is used); identity when None.
    """

    name = "ekf"
    measures_motion = True

    def __init__(self, cfg: EkfConfig | None = None, T_body_imu: np.ndarray | None = None):
        self.cfg = cfg or EkfConfig()
        R = np.eye(3) if T_body_imu is None else np.asarray(T_body_imu, np.float64)[:3, :3]
        self._R_body_imu = R.copy()  # row 2: the body z of the gyroscope; row 0: the body x of the specific force
        self._gate = {d: chi2_quantile(self.cfg.gate_probability, d) for d in (2, 3)}
        c = self.cfg
        self._q_diag = np.array(
            [
                c.position_rw_m_rts**2,
                c.position_rw_m_rts**2,
                c.yaw_rw_rad_rts**2,
                c.speed_rw_mps_rts**2,
                c.gyro_bias_rw_radps_rts**2,
                c.accel_bias_rw_mps2_rts**2,
            ]
        )
        self._q_input = np.array([c.gyro_noise_density_radps_rthz**2, c.accel_noise_density_mps2_rthz**2])
        self._q_gap = np.array([c.gap_yaw_rate_density_radps_rthz**2, c.gap_accel_density_mps2_rthz**2])
        self._initialized = False

    # ------------------------------------------------------------ interface

    def initialize(self, t0_s: float, initial: InitialState) -> None:
        T = np.asarray(initial.T_world_body, np.float64)
        yaw = float(yaw_of_R(T[:3, :3]))
        v0 = 0.0
        if initial.velocity_world_mps is not None:
            vel = np.asarray(initial.velocity_world_mps, np.float64)
            v0 = float(vel[0] * math.cos(yaw) + vel[1] * math.sin(yaw))
        self._x = np.array([T[0, 3], T[1, 3], yaw, v0, 0.0, 0.0])
        P = np.zeros((_N, _N))
        P[:3, :3] = np.asarray(initial.cov_xy_yaw, np.float64)
        P[3, 3] = initial.velocity_sigma_mps**2
        P[4, 4] = self.cfg.gyro_bias_sigma_radps**2
        P[5, 5] = self.cfg.accel_bias_sigma_mps2**2
        self._P = P
        self._z_m = float(T[2, 3])
        self._t = float(t0_s)
        self._u: tuple[float, float] | None = None  # last IMU input (yaw rate, forward accel)
        # the tilt (world up in the body frame) at the newest buffered sample, that sample's time and body rate
        self._up_body = T[2, :3].copy()  # R_world_body^T e_z
        self._up_t_s = float(t0_s)
        self._up_rate_body_radps: np.ndarray | None = None
        self._t_u = -math.inf  # its sample time
        self._buf_t = np.zeros(0)
        self._buf_u = np.zeros((0, 2))
        self._states: list[StateEstimate] = []
        self._t_accepted = float(t0_s)  # time of the last accepted measurement (or of the initial state)
        self.stats = {"imu_samples": 0, "updates": 0, "rejected": 0, "resets": 0, "gaps": 0}
        self.rejected_t_s: list[float] = []  # measurements the gate rejected
        self.nis: list[float] = []
        # relative motions: the pose (x, y, yaw) cloned at the anchor epoch and its cross-covariances (stochastic
        # cloning), and the motion to apply in the next step
        self._clone: np.ndarray | None = None
        self._P_xc = np.zeros((_N, 3))
        self._P_cc = np.zeros((3, 3))
        self._pending = PendingMotion()
        self.stats.update(motions=0, motions_rejected=0, relocalized=0)
        self._widen_cov: np.ndarray | None = None  # (relocalize) added to the pose covariance before the next update
        self._initialized = True

    def add_imu(self, samples: ImuSamples) -> None:
        """Buffers IMU samples; samples not after the newest one already given are ignored (validate first)."""
        self._require_init()
        if len(samples) == 0:
            return
        t = samples.t_s
        last = self._buf_t[-1] if len(self._buf_t) else self._t
        if t[0] <= last and not (len(self._buf_t) == 0 and t[0] == self._t):
            keep = t > last
            t = t[keep]
            if len(t) == 0:
                return
            samples = ImuSamples(t, samples.accel_mps2[keep], samples.gyro_radps[keep])
        R = self._R_body_imu
        u = np.stack([samples.gyro_radps @ R[2], samples.accel_mps2 @ R[0]], axis=1)
        if self.cfg.tilt_from_gyro:
            u[:, 1] -= self.cfg.gravity_mps2 * self._tilt(t, samples.gyro_radps @ R.T)[:, 0]
        self._buf_t = np.concatenate([self._buf_t, t])
        self._buf_u = np.concatenate([self._buf_u, u])
        self.stats["imu_samples"] += len(t)

    def _tilt(self, t_s: np.ndarray, gyro_body_radps: np.ndarray) -> np.ndarray:
        """The world's up direction in the body frame at each new sample's time, shape (K, 3): carried from the
        newest sample before them by the gyroscope, each rate held until the next sample but for at most
        ``max_gap_s`` (the first sample's rate is held backwards to the start)."""
        held = gyro_body_radps[:1] if self._up_rate_body_radps is None else self._up_rate_body_radps[None]
        rates = np.ascontiguousarray(np.concatenate([held, gyro_body_radps[:-1]]))
        dt_s = np.minimum(np.diff(t_s, prepend=self._up_t_s), self.cfg.max_gap_s)
        tau_s = self.cfg.tilt_level_time_s
        up = ctra_kernel.track_up(self._up_body, rates, dt_s, 0.0 if tau_s is None else 1.0 / tau_s)[1:]
        self._up_body, self._up_t_s, self._up_rate_body_radps = (
            up[-1].copy(),
            float(t_s[-1]),
            gyro_body_radps[-1].copy(),
        )
        return up

    def predict(self, t_s: float) -> StateEstimate:
        self._require_init()
        x, P, _, _, _ = self._propagate(float(t_s))
        return self._estimate(float(t_s), x, P)

    def mark_motion_anchor(self) -> None:
        """Clones the current pose: the next relative motion (:meth:`add_motion`) starts at this epoch."""
        self._require_init()
        self._clone = self._x[:3].copy()
        self._pending.mark(self._t)
        self._P_xc = self._P[:, :3].copy()
        self._P_cc = self._P[:3, :3].copy()

    def relocalize(self, cov_xy_yaw: np.ndarray) -> None:
        """Widens the pose covariance by ``cov_xy_yaw`` (shape (3, 3)) just before the next step's measurement
        update (the gate included), as if the motion since the last epoch had that much more process noise."""
        self._require_init()
        self._widen_cov = np.asarray(cov_xy_yaw, np.float64).reshape(3, 3)

    def add_motion(self, motion: RelativeMotion) -> None:
        """A relative motion from the anchor epoch to the next :meth:`step`'s, applied in that step (before its
        pose measurement); ignored without an anchor at its start."""
        self._require_init()
        if self._clone is not None:
            self._pending.offer(motion)

    def step(self, t_s: float, measurement: PoseMeasurement | None = None) -> StateEstimate:
        self._require_init()
        t_s = float(t_s)
        self._x, self._P, n_used, n_gaps, Phi = self._propagate(t_s, self._clone is not None)
        if self._clone is not None:
            self._P_xc = Phi @ self._P_xc
        self.stats["gaps"] += n_gaps
        if n_used:
            self._u, self._t_u = tuple(self._buf_u[n_used - 1]), float(self._buf_t[n_used - 1])
        self._buf_t, self._buf_u = self._buf_t[n_used:], self._buf_u[n_used:]
        self._t = t_s
        if self._pending.motion is not None:  # epochs between the anchor and the motion's end keep the clone
            motion = self._pending.take(t_s)
            if motion is not None:
                self._update_motion(motion)
            self._clone = None
            self._pending.clear()
        if measurement is not None:
            if self._widen_cov is not None:
                self._P[:3, :3] += self._widen_cov
                self.stats["relocalized"] += 1
            self._update(measurement)
        self._widen_cov = None
        est = self._estimate(t_s, self._x, self._P)
        self._states.append(est)
        return est

    def causal_trajectory(self) -> Trajectory:
        return Trajectory.from_states(self._states, self.name)

    # ------------------------------------------------------------ internals

    def _require_init(self) -> None:
        if not self._initialized:
            raise RuntimeError(f"{type(self).__name__}: call initialize() first")

    @property
    def state(self) -> np.ndarray:
        """The current state (copy), shape (6,) (see :data:`STATE_NAMES`)."""
        return self._x.copy()

    @property
    def covariance(self) -> np.ndarray:
        """The current state covariance (copy), shape (6, 6)."""
        return self._P.copy()

    def _propagate(
        self, t_s: float, transition: bool = False
    ) -> tuple[np.ndarray, np.ndarray, int, int, np.ndarray | None]:
        """State and covariance at ``t_s`` from the buffered IMU, nothing changed.

        Each sample's input is held (zero-order hold) until the next sample, but for at most ``max_gap_s``
        after its time; beyond that the interval is bridged (zero inputs, gap noise densities).

        Returns:
            state, covariance, number of buffered samples used, number of gaps that began, and (with
            ``transition``) the state transition over the whole interval, (6, 6), else None.
        """
        if t_s < self._t - 1e-9:
            raise ValueError(f"{self.name}: time {t_s:.6f} s is before the filter's time {self._t:.6f} s")
        n = int(np.searchsorted(self._buf_t, t_s, side="right"))
        t_u0 = self._t_u
        if self._u is not None:
            u0 = np.array(self._u)
        elif len(self._buf_t) and self._buf_t[0] - self._t <= self.cfg.max_gap_s:
            # before the first sample after the start: hold that sample backwards (it is at most max_gap_s away)
            u0, t_u0 = self._buf_u[0], float(self._buf_t[0])
        else:
            u0 = np.zeros(2)
        # each interval's held part, then its bridged part, in time order (geoloc/estimation/ctra_kernel.py)
        x, P, Phi, pieces, n_gaps = ctra_kernel.propagate(
            self._x, self._P, self._t, t_s, self._buf_t[:n], self._buf_u[:n], u0, t_u0, self.cfg.max_gap_s,
            self._q_input, self._q_gap, self._q_diag, transition
        )  # fmt: skip
        Phi = Phi if transition else None
        if pieces == 0:
            return x, P, n, 0, Phi
        if not self.cfg.allow_reverse and x[3] < 0.0 and P[3, 3] < 1.0:
            x[3] = 0.0  # state projection onto v >= 0 (covariance kept), once the speed is known to 1 m/s
        return x, 0.5 * (P + P.T), n, n_gaps, Phi

    def _update(self, m: PoseMeasurement) -> None:
        d = 3 if m.has_yaw else 2
        gate_d2 = self._gate[d] if self.cfg.gate else math.inf
        z, cov_z = np.asarray(m.z, np.float64), np.asarray(m.cov, np.float64)
        d2, accepted, x, P = ctra_kernel.measurement_update(self._x, self._P, z, cov_z, gate_d2)
        self.nis.append(d2)
        if not accepted:
            self.stats["rejected"] += 1
            self.rejected_t_s.append(m.t_s)
            log.debug("%s: measurement at t=%.3f s rejected (Mahalanobis^2 %.1f)", self.name, m.t_s, d2)
            if 0 < self.cfg.reset_after_s < m.t_s - self._t_accepted:
                self._reset_to(m)
            return
        s_max = self.cfg.reset_max_sigma_m
        if s_max is None or position_sigma_m(cov_z) <= s_max:
            self._t_accepted = m.t_s
        self._x, self._P = x, P
        self.stats["updates"] += 1

    def _update_motion(self, motion: RelativeMotion) -> None:
        """The relative pose from the cloned pose c to the current one, ``h = (Rot(-c_yaw) (p - c_p), yaw -
        c_yaw)``, as a joint update of the state and the clone (docs/ekf.md, "Relative motion")."""
        z, R = motion.planar()
        c, x = self._clone, self._x
        cs, sn = math.cos(c[2]), math.sin(c[2])
        d = x[:2] - c[:2]
        Rt = np.array([[cs, sn], [-sn, cs]])  # Rot(-c_yaw)
        h = np.array([*(Rt @ d), x[2] - c[2]])
        H = np.zeros((3, _N + 3))
        H[:2, :2], H[2, 2] = Rt, 1.0
        H[:2, _N : _N + 2], H[2, _N + 2] = -Rt, -1.0
        H[:2, _N + 2] = np.array([[-sn, cs], [-cs, -sn]]) @ d
        P = np.block([[self._P, self._P_xc], [self._P_xc.T, self._P_cc]])
        y = z - h
        y[2] = wrap_angle_rad(y[2])
        S = H @ P @ H.T + R
        S_inv = np.linalg.inv(S)
        d2 = float(y @ S_inv @ y)
        if self.cfg.gate and d2 > self._gate[3]:
            self.stats["motions_rejected"] += 1
            log.debug("%s: relative motion to t=%.3f s rejected (Mahalanobis^2 %.1f)", self.name, motion.t_to_s, d2)
            return
        K = P @ H.T @ S_inv
        IKH = np.eye(_N + 3) - K @ H
        P = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form
        self._x = x + (K @ y)[:_N]
        self._x[2] = wrap_angle_rad(self._x[2])
        self._P = 0.5 * (P[:_N, :_N] + P[:_N, :_N].T)
        self.stats["motions"] += 1

    def _reset_to(self, m: PoseMeasurement) -> None:
        """Re-initialises position (and yaw) from a measurement; speed, biases and their covariance kept."""
        d = 3 if m.has_yaw else 2
        n = sum(1 for t in self.rejected_t_s if t > self._t_accepted)
        log.warning(
            "%s: no measurement accepted for %.1f s (%d rejected by the gate: the prediction drifted, e.g. in a "
            "turn the motion model does not follow, or the measurements jumped); re-initialising from the one at "
            "t=%.3f s",
            self.name,
            m.t_s - self._t_accepted,
            n,
            m.t_s,
        )
        self._x[:d] = m.z
        self._P[:d, :] = 0.0
        self._P[:, :d] = 0.0
        self._P[:d, :d] = m.cov
        self._clone = None  # the anchor's cross-covariances no longer hold
        self._pending.clear()
        self._t_accepted = m.t_s
        self.stats["resets"] += 1

    def statistics(self) -> dict:
        if not getattr(self, "stats", None):
            return {}
        return {
            "stats": dict(self.stats),
            "rejected": self.stats["rejected"],  # the same keys as iSAM2's
            "resets": self.stats["resets"],
            "rejected_t_s": list(self.rejected_t_s),
        }

    def _estimate(self, t_s: float, x: np.ndarray, P: np.ndarray) -> StateEstimate:
        T = T_from_xy_yaw(x[0], x[1], x[2], self._z_m)
        return StateEstimate(t_s, T, P[:3, :3].copy(), np.array([x[3] * T[0, 0], x[3] * T[1, 0], 0.0]))


class ImuOnlyEkf(EkfEstimator):
    """IMU-only dead reckoning: the same EKF, ignoring every measurement (the reference row of comparisons)."""

    name = "imu_only"

    def step(self, t_s: float, measurement: PoseMeasurement | None = None) -> StateEstimate:
        return super().step(t_s, None)


#: the registry's specs (geoloc.estimation.registry; entry point ``geoloc.estimators``)
SPECS = (
    EstimatorSpec(
        name="imu_only",
        schema=EkfConfig,
        config_file="estimators/ekf.yaml",
        build=lambda cfg, T_body_imu, configs: ImuOnlyEkf(cfg, T_body_imu),
        rows=(("imu_only", "causal"),),
        takes_measurements=False,
        order=0,
        description="IMU-only dead reckoning (the EKF fed no measurements)",
    ),
    EstimatorSpec(
        name="ekf",
        schema=EkfConfig,
        config_file="estimators/ekf.yaml",
        build=lambda cfg, T_body_imu, configs: EkfEstimator(cfg, T_body_imu),
        rows=(("ekf", "causal"),),
        order=10,
        description="the paper's CTRA EKF",
    ),
)
