"""Pose smoothing: a constant-velocity Kalman filter on T_cam_head (numpy only, pure).

Why: registration of one frame to the reference has a frame-to-frame jitter (Kinect v2
nominal profile, library head ``average``: ~0.13 mm / 0.15 deg RMS, ``tests/bench/
head_tracking.py --ablate average``) on top of a slowly varying bias that no filter can remove
without lag. A constant-velocity model predicts the head's pose exactly while it moves at a
constant rate, so the filter removes part of the jitter without a steady-state lag on such
motion; on an acceleration ``a`` it lags by about ``a dt^2 (1 - alpha) / alpha`` (alpha the
position gain), a small fraction of one frame's motion at the turn and nod profiles' peak
accelerations (the issue's "no lag beyond a frame").

The state per degree of freedom is (position, velocity): the rotation as a rotation vector of
``R_cam_head`` relative to the prediction (camera axes, left perturbation, as
``HeadTracker._predict`` extrapolates), the translation of the H_track origin in the camera.
Each of the six is a two-state Kalman filter with white-noise acceleration (Bar-Shalom et al.
2001, "Estimation with Applications to Tracking and Navigation", sec. 6.3.2, the discrete
white-noise-acceleration model), independent of the others. Measurement noise and
acceleration spread are settings (tuned on the tuned split of the bench only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import rotation_from_vector, rotation_vector
from tmsbot.services.head_tracker.jitter import JitterEstimate


@dataclass(frozen=True)
class SmoothingSettings:
    """Constant-velocity Kalman filter parameters (SI units).

    Attributes
    ----------
    enabled : bool
        False reports every registration as it is (no filter).
    meas_sigma_rad, meas_sigma_m : float
        Standard deviation of one registration's rotation (rad, per axis) and H_track origin
        (m, per axis) about the truth, frame to frame.
    accel_sigma_rad_s2, accel_sigma_m_s2 : float
        Standard deviation of the head's angular (rad/s^2) and linear (m/s^2) acceleration,
        white between frames. Larger follows sudden motion more closely and smooths less.
    cov_scale : float
        Factor on the registration's own standard deviations when a measurement comes with its
        covariance (that covariance assumes white noise; Kinect v2 noise is partly
        correlated, so the real spread is larger).
    floor_sigma_rad, floor_sigma_m : float
        Added to that covariance (per axis): what no frame pins better than.
    max_gap_s : float
        A gap between frames longer than this restarts the filter at the measurement (the
        velocity is not extrapolated over a stalled camera).
    adaptive_noise : bool
        Scale the measurement covariance to the registrations' own frame-to-frame spread,
        measured over the last ``noise_window`` frames (``jitter.JitterEstimate``): a noisy
        sensor is smoothed as its noise asks, a clean one followed closely.
    noise_window : int
        Frames the measured spread is taken over (its median of second differences).
    """

    enabled: bool = True
    meas_sigma_rad: float = float(np.radians(0.15))
    meas_sigma_m: float = 0.00015
    accel_sigma_rad_s2: float = float(np.radians(30.0))
    accel_sigma_m_s2: float = 0.03
    cov_scale: float = 5.0
    floor_sigma_rad: float = float(np.radians(0.02))
    floor_sigma_m: float = 0.00002
    max_gap_s: float = 0.2
    adaptive_noise: bool = True
    noise_window: int = 45

    def __post_init__(self) -> None:
        values = (self.meas_sigma_rad, self.meas_sigma_m, self.accel_sigma_rad_s2,
                  self.accel_sigma_m_s2, self.cov_scale, self.floor_sigma_rad,
                  self.floor_sigma_m, self.max_gap_s)  # fmt: skip
        if min(values) <= 0.0:
            raise ValueError(f"smoothing sigmas and max_gap_s must be > 0, got {values}")
        if self.noise_window < 15:
            raise ValueError(f"noise_window must be >= 15 frames, got {self.noise_window}")


class PoseFilter:
    """Constant-velocity Kalman filter of ``T_cam_head`` (4, 4) over stamped measurements.

    The state is 12-dimensional: a perturbation of the pose (rotation vector in camera axes,
    left; H_track origin in the camera) and its rate. A measurement may come with its
    covariance (the registration's, :attr:`register.Registration.cov_head`), which is mapped to
    these coordinates and scaled by ``cov_scale**2``; directions a frame pins well then count
    more than directions it barely sees. Without one, ``meas_sigma_*`` is used.

    Parameters
    ----------
    settings : SmoothingSettings, optional
    """

    def __init__(self, settings: SmoothingSettings | None = None) -> None:
        self.s = settings or SmoothingSettings()
        s = self.s
        self._r2 = np.array([s.meas_sigma_rad] * 3 + [s.meas_sigma_m] * 3) ** 2  # (6,)
        self._floor2 = np.array([s.floor_sigma_rad] * 3 + [s.floor_sigma_m] * 3) ** 2
        self._q2 = np.array([s.accel_sigma_rad_s2] * 3 + [s.accel_sigma_m_s2] * 3) ** 2
        self.jitter = JitterEstimate(window=s.noise_window, min_samples=15)
        self.reset()

    def reset(self) -> None:
        """Forget the state (the next measurement starts the filter)."""
        self.T_cam_head: np.ndarray | None = None
        self.velocity = np.zeros(6)  # (omega_cam rad/s, v_cam m/s)
        self._P = np.zeros((12, 12))
        self._stamp_ns: int | None = None
        self.jitter.reset()

    def _meas_cov(self, T_meas: np.ndarray, cov_head: np.ndarray | None) -> np.ndarray:
        """(6, 6) measurement covariance in the filter's coordinates."""
        if cov_head is None:
            return np.diag(self._r2)
        # T_cam_head = inv(T_head_cam); a left perturbation (w, d) of T_head_cam in H_track
        # axes is, to first order, a left rotation -R w and an origin shift -R d in the camera.
        A = np.zeros((6, 6))
        A[:3, :3] = A[3:, 3:] = -T_meas[:3, :3]
        return self.s.cov_scale**2 * (A @ cov_head @ A.T) + np.diag(self._floor2)

    def _matched(self, R_meas: np.ndarray) -> np.ndarray:
        """``R_meas`` (6, 6) with its rotation and translation blocks each scaled so that their
        mean per-axis variance is the measured jitter's (at least the floor's); its shape,
        which directions a frame pins better, is kept. Unscaled before the jitter is known."""
        scale = np.ones(6)
        blocks = ((slice(0, 3), self.jitter.sigma_rad(), self.s.floor_sigma_rad),
                  (slice(3, 6), self.jitter.sigma_m(), self.s.floor_sigma_m))  # fmt: skip
        for block, sigma, floor in blocks:
            level = float(np.trace(R_meas[block, block])) / 3.0
            if sigma is not None and level > 0.0:
                scale[block] = np.sqrt(max(sigma, floor) ** 2 / level)
        return R_meas * np.outer(scale, scale)

    def _start(self, T: np.ndarray, stamp_ns: int, R_meas: np.ndarray) -> np.ndarray:
        self.T_cam_head = np.array(T, dtype=np.float64)
        self.velocity = np.zeros(6)
        self._P = np.zeros((12, 12))
        self._P[:6, :6] = R_meas
        # An unknown velocity: a head can start at any speed up to a few tens of deg/s.
        self._P[6:, 6:] = np.diag(np.array([np.radians(30.0)] * 3 + [0.05] * 3) ** 2)
        self._stamp_ns = int(stamp_ns)
        return self.T_cam_head.copy()

    def predict(self, stamp_ns: int) -> np.ndarray | None:
        """The filter's constant-velocity prediction of T_cam_head at ``stamp_ns`` (4, 4), or
        None before the first measurement or past ``max_gap_s``."""
        if self.T_cam_head is None or self._stamp_ns is None:
            return None
        dt = (int(stamp_ns) - self._stamp_ns) * 1e-9
        if dt < 0.0 or dt > self.s.max_gap_s:
            return None
        T = np.eye(4)
        T[:3, :3] = rotation_from_vector(self.velocity[:3] * dt) @ self.T_cam_head[:3, :3]
        T[:3, 3] = self.T_cam_head[:3, 3] + self.velocity[3:] * dt
        return T

    def update(
        self, T_meas: np.ndarray, stamp_ns: int, cov_head: np.ndarray | None = None
    ) -> np.ndarray:
        """Fuse one registered pose ``T_meas`` (4, 4) taken at ``stamp_ns``, with its
        registration covariance ``cov_head`` (6, 6, optional; see the class); return the
        filtered T_cam_head (4, 4)."""
        if not self.s.enabled:
            self._stamp_ns = int(stamp_ns)
            self.T_cam_head = np.array(T_meas, dtype=np.float64)
            return self.T_cam_head.copy()
        R_meas = self._meas_cov(T_meas, cov_head)
        T_pred = self.predict(stamp_ns)
        if T_pred is None:
            self.jitter.reset()
        if self.s.adaptive_noise:
            self.jitter.add(T_meas[:3, :3], T_meas[:3, 3], stamp_ns)
            R_meas = self._matched(R_meas)
        if T_pred is None:
            return self._start(T_meas, stamp_ns, R_meas)
        dt = (int(stamp_ns) - self._stamp_ns) * 1e-9
        # Predict the covariance (discrete white-noise acceleration, per degree of freedom).
        F = np.eye(12)
        F[:6, 6:] = dt * np.eye(6)
        Q = np.zeros((12, 12))
        Q[:6, :6] = np.diag(0.25 * dt**4 * self._q2)
        Q[:6, 6:] = Q[6:, :6] = np.diag(0.5 * dt**3 * self._q2)
        Q[6:, 6:] = np.diag(dt * dt * self._q2)
        P = F @ self._P @ F.T + Q
        # Innovation: rotation as a left rotation vector, translation as a difference.
        z = np.empty(6)
        z[:3] = rotation_vector(T_meas[:3, :3] @ T_pred[:3, :3].T)
        z[3:] = T_meas[:3, 3] - T_pred[:3, 3]
        S = P[:6, :6] + R_meas
        K = np.linalg.solve(S, P[:6, :]).T  # (12, 6) = P H^T S^-1, S symmetric
        dx = K @ z
        T = np.eye(4)
        T[:3, :3] = rotation_from_vector(dx[:3]) @ T_pred[:3, :3]
        T[:3, 3] = T_pred[:3, 3] + dx[3:6]
        self.velocity = self.velocity + dx[6:]
        P = P - K @ P[:6, :]
        self._P = 0.5 * (P + P.T)
        self.T_cam_head = T
        self._stamp_ns = int(stamp_ns)
        return T.copy()
