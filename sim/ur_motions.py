"""The joint trajectories the emulated UR controller generates itself, one control period at a
time: a velocity ramp (``speedJ``, the stops) and a trapezoidal ``moveJ``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Ramp:
    """Joints toward velocity ``qd_target`` (rad/s) at ``acc`` (rad/s^2) of the leading joint."""

    qd_target: np.ndarray
    acc: float
    #: Done when the target velocity is reached (stops); speedJ runs until replaced.
    finishes: bool

    def advance(self, q: np.ndarray, qd: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        dv = self.qd_target - qd
        scale = min(1.0, self.acc * dt / max(float(np.abs(dv).max()), 1e-12))
        qd_next = qd + dv * scale
        return q + 0.5 * (qd + qd_next) * dt, qd_next

    def done(self, qd: np.ndarray) -> bool:
        return self.finishes and bool(np.all(np.abs(qd - self.qd_target) < 1e-9))


@dataclass
class MoveJ:
    """Trapezoidal joint move: all joints start and end together; the leading joint moves at
    ``speed`` (rad/s) and ``acc`` (rad/s^2), as URScript's ``movej(q, a, v)`` from rest."""

    q_start: np.ndarray
    q_goal: np.ndarray
    speed: float
    acc: float
    t_s: float = 0.0
    t_acc: float = field(init=False)
    t_total: float = field(init=False)

    def __post_init__(self) -> None:
        d = float(np.abs(self.q_goal - self.q_start).max())
        self.t_acc = self.speed / self.acc
        if d < self.speed * self.t_acc:  # triangular: never reaches the speed
            self.t_acc = float(np.sqrt(d / self.acc))
            self.t_total = 2.0 * self.t_acc
        else:
            self.t_total = d / self.speed + self.t_acc
        self._d = max(d, 1e-12)

    def _s(self, t: float) -> tuple[float, float]:
        """Path fraction (0..1) and its rate (1/s) at time ``t``."""
        a, ta, T = self.acc / self._d, self.t_acc, self.t_total
        v = a * ta
        if t <= 0.0:
            return 0.0, 0.0
        if t >= T:
            return 1.0, 0.0
        if t < ta:
            return 0.5 * a * t * t, a * t
        if t <= T - ta:
            return 0.5 * a * ta * ta + v * (t - ta), v
        r = T - t
        return 1.0 - 0.5 * a * r * r, a * r

    def advance(self, q: np.ndarray, qd: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        self.t_s += dt
        s, ds = self._s(self.t_s)
        span = self.q_goal - self.q_start
        return self.q_start + s * span, ds * span

    def done(self, qd: np.ndarray) -> bool:
        return self.t_s >= self.t_total
