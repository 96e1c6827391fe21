"""The frame-to-frame spread of the registered head poses, estimated from the poses themselves.

Why: the pose filter (``smooth.PoseFilter``) weighs each registration by a measurement
covariance. The registration's own covariance assumes white per-pixel noise; on a Kinect v2,
whose per-frame depth noise is smooth over several pixels, one frame's face tilts as a whole
and a registration is several times farther off than that covariance says (library head
``average`` in the clinic, ``nominal`` profile: ~0.5 deg and ~0.5 mm per axis, white in time,
``tests/bench/clinic_track.py``). On a clean sensor it is a few hundredths. No constant fits
both, so the filter takes the larger of its model's spread and the one measured here.

How: a second difference of three consecutive poses removes the pose and a constant rate, so
what is left is the measurements' white spread (and the head's acceleration times dt^2: at
30 Hz a turn's 100 deg/s^2 is 0.1 deg, small against the noise it is meant to see, and a
sudden turn's few frames are outliers the median ignores). Over a window of recent frames,
per component, the median absolute normalised second difference / 0.6745 is the spread (the
normal distribution's MAD factor). Pure numpy.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from tmsbot.schemas.geometry import rotation_vector

#: Median of |x| for a standard normal x.
MAD_NORMAL = 0.6744897501960817


class JitterEstimate:
    """Running robust estimate of a pose measurement's white spread, rotation and translation.

    Parameters
    ----------
    window : int
        Second differences kept (one per frame after the third); the estimate is the median
        over them, pooled over the three axes.
    min_samples : int
        Second differences needed before an estimate is given.
    """

    def __init__(self, window: int = 45, min_samples: int = 15) -> None:
        if window < 1 or not 1 <= min_samples <= window:
            raise ValueError(f"need window >= min_samples >= 1, got {window}, {min_samples}")
        self.window = int(window)
        self.min_samples = int(min_samples)
        self.reset()

    def reset(self) -> None:
        """Forget every pose (a restarted filter, a gap, a lost head)."""
        self._poses: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=3)
        self._rot: deque[np.ndarray] = deque(maxlen=self.window)
        self._trans: deque[np.ndarray] = deque(maxlen=self.window)

    def add(self, R: np.ndarray, t: np.ndarray, stamp_ns: int) -> None:
        """One measured pose: rotation ``R`` (3, 3), translation ``t`` (3,) m, at ``stamp_ns``.
        A stamp not after the previous one restarts the estimate's triple."""
        if self._poses and int(stamp_ns) <= self._poses[-1][0]:
            self._poses.clear()
        self._poses.append((int(stamp_ns), np.asarray(R, float), np.asarray(t, float)))
        if len(self._poses) < 3:
            return
        (s0, R0, t0), (s1, R1, t1), (s2, R2, t2) = self._poses
        r = (s2 - s1) / (s1 - s0)
        # e = z2 - z1 - r (z1 - z0): variance sigma^2 (1 + (1 + r)^2 + r^2) for white z.
        norm = 1.0 / np.sqrt(1.0 + (1.0 + r) ** 2 + r * r)
        step1 = rotation_vector(R1 @ R0.T)
        step2 = rotation_vector(R2 @ R1.T)
        self._rot.append(norm * (step2 - r * step1))
        self._trans.append(norm * ((t2 - t1) - r * (t1 - t0)))

    @property
    def samples(self) -> int:
        """Second differences in the window."""
        return len(self._rot)

    def _sigma(self, values: deque) -> float | None:
        if len(values) < self.min_samples:
            return None
        return float(np.median(np.abs(np.asarray(values))) / MAD_NORMAL)

    def sigma_rad(self) -> float | None:
        """Per-axis spread of the rotation (rad), or None before ``min_samples``."""
        return self._sigma(self._rot)

    def sigma_m(self) -> float | None:
        """Per-axis spread of the translation (m), or None before ``min_samples``."""
        return self._sigma(self._trans)
