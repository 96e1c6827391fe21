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
        #: The newest pose (stamp, R, t) and the step into it (dt ns, rotation, translation).
        self._pose: tuple[int, np.ndarray, np.ndarray] | None = None
        self._step: tuple[int, np.ndarray, np.ndarray] | None = None
        self._rot = np.zeros((self.window, 3))
        self._trans = np.zeros((self.window, 3))
        self._n = 0  # second differences stored (at most window)
        self._next = 0  # ring index of the next one

    def add(self, R: np.ndarray, t: np.ndarray, stamp_ns: int) -> None:
        """One measured pose: rotation ``R`` (3, 3), translation ``t`` (3,) m, at ``stamp_ns``.
        A stamp not after the previous one restarts the estimate's triple."""
        R, t, stamp_ns = np.asarray(R, float), np.asarray(t, float), int(stamp_ns)
        if self._pose is not None and stamp_ns <= self._pose[0]:
            self._pose = self._step = None
        if self._pose is None:
            self._pose = (stamp_ns, R, t)
            return
        s1, R1, t1 = self._pose
        step = (stamp_ns - s1, rotation_vector(R @ R1.T), t - t1)
        self._pose = (stamp_ns, R, t)
        previous, self._step = self._step, step
        if previous is None:
            return
        r = step[0] / previous[0]
        # e = z2 - z1 - r (z1 - z0): variance sigma^2 (1 + (1 + r)^2 + r^2) for white z.
        norm = 1.0 / np.sqrt(1.0 + (1.0 + r) ** 2 + r * r)
        self._rot[self._next] = norm * (step[1] - r * previous[1])
        self._trans[self._next] = norm * (step[2] - r * previous[2])
        self._next = (self._next + 1) % self.window
        self._n = min(self._n + 1, self.window)

    @property
    def samples(self) -> int:
        """Second differences in the window."""
        return self._n

    def _sigma(self, values: np.ndarray) -> float | None:
        if self._n < self.min_samples:
            return None
        return float(np.median(np.abs(values[: self._n])) / MAD_NORMAL)

    def sigma_rad(self) -> float | None:
        """Per-axis spread of the rotation (rad), or None before ``min_samples``."""
        return self._sigma(self._rot)

    def sigma_m(self) -> float | None:
        """Per-axis spread of the translation (m), or None before ``min_samples``."""
        return self._sigma(self._trans)
