"""Controller-rate set-points toward the newest joint command, within speed and acceleration limits.

A per-joint second-order follower: each period the commanded velocity is the target's own
velocity plus the fastest approach that can still brake to the target under the acceleration
limit, capped by the speed limit; the change of velocity per period is capped by the
acceleration limit. So ``|qd| <= v_max`` and ``|qdd| <= a_max`` always hold, a static target is
reached with an overshoot of at most ``a_max dt^2``, and a target moving slower than ``v_max`` is
followed with no lag once caught up.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CommandSmoother", "Follower", "braking_distance", "follow_step"]


def _vec6(x: object, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (6,):
        raise ValueError(f"{name} must be (6,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def follow_step(q, qd, q_target, qd_target, dt_s, v_max, a_max) -> tuple[np.ndarray, np.ndarray]:
    """One control period of the follower.

    Parameters
    ----------
    q, qd : (6,) float
        Current set-point (rad) and its velocity (rad/s).
    q_target, qd_target : (6,) float
        Where to go (rad) and the target's own velocity (rad/s; zeros for a fixed target).
    dt_s : float
        Control period (s), > 0.
    v_max, a_max : (6,) float
        Speed (rad/s) and acceleration (rad/s^2) limits, > 0.

    Returns
    -------
    (q_next, qd_next) : (6,) float each

    Raises
    ------
    ValueError
        Wrong shapes, non-finite values, non-positive period or limits.
    """
    q, qd = _vec6(q, "q"), _vec6(qd, "qd")
    q_target, qd_target = _vec6(q_target, "q_target"), _vec6(qd_target, "qd_target")
    v_max, a_max = _vec6(v_max, "v_max"), _vec6(a_max, "a_max")
    if not dt_s > 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    if np.any(v_max <= 0) or np.any(a_max <= 0):
        raise ValueError("v_max and a_max must be > 0")
    e = q_target - q
    ae = np.abs(e)
    # Braking speed of the discrete system (q += v dt, |dv| <= a dt) that stops exactly at e.
    half = 0.5 * a_max * dt_s
    v_brake = np.sqrt(2.0 * a_max * ae + half * half) - half
    v_des = qd_target + np.sign(e) * np.minimum(v_brake, ae / dt_s)
    v_des = np.clip(v_des, -v_max, v_max)
    qd_next = qd + np.clip(v_des - qd, -a_max * dt_s, a_max * dt_s)
    q_next = q + qd_next * dt_s
    # A joint with a fixed target that crosses it this period has arrived: snap and stop it
    # (only if it can stop within one period's acceleration).
    crossed = (np.sign(q_target - q_next) != np.sign(e)) | (np.abs(q_target - q_next) < 1e-12)
    snap = crossed & (qd_target == 0.0) & (np.abs(qd) <= a_max * dt_s)
    q_next = np.where(snap, q_target, q_next)
    qd_next = np.where(snap, 0.0, qd_next)
    return q_next, qd_next


def _step_s(dt_s: float | None, period_s: float) -> float:
    """The step (s) of one call: ``dt_s`` if given (> 0), else the period."""
    if dt_s is None:
        return period_s
    if not dt_s > 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    return float(dt_s)


def _common_scale(x: np.ndarray, limit: np.ndarray) -> float:
    """The largest factor in [0, 1] that keeps every ``|factor * x_j| <= limit_j``."""
    ax = np.abs(x)
    moving = ax > 0.0
    return min(1.0, float(np.min(limit[moving] / ax[moving]))) if moving.any() else 1.0


def braking_distance(qd: np.ndarray, a_max: np.ndarray) -> np.ndarray:
    """Distance (rad) each joint travels braking from ``qd`` (6,) at ``a_max`` (6,)."""
    return np.asarray(qd) ** 2 / (2.0 * np.asarray(a_max))


class Follower:
    """Stateful :func:`follow_step`: holds the set-point and its velocity between periods."""

    def __init__(self, v_max, a_max, dt_s: float) -> None:
        self.v_max, self.a_max = _vec6(v_max, "v_max"), _vec6(a_max, "a_max")
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self.dt_s = float(dt_s)
        self.q: np.ndarray | None = None
        self.qd = np.zeros(6)

    def reset(self, q: np.ndarray) -> None:
        """Start from ``q`` (6,) at rest (the measured position)."""
        self.q, self.qd = _vec6(q, "q").copy(), np.zeros(6)

    def _dt(self, dt_s: float | None) -> float:
        return _step_s(dt_s, self.dt_s)

    def step(
        self, q_target, qd_target=None, dt_s: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance one period (``dt_s`` s, default the follower's period) toward ``q_target``
        (6,); returns the new (q, qd)."""
        if self.q is None:
            raise ValueError("Follower.reset(q) must be called before step()")
        qd_target = np.zeros(6) if qd_target is None else qd_target
        self.q, self.qd = follow_step(
            self.q, self.qd, q_target, qd_target, self._dt(dt_s), self.v_max, self.a_max
        )
        return self.q, self.qd

    def step_together(
        self, q_path, dt_s: float | None = None
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Advance one period (``dt_s`` s, default the follower's period) onto the path point
        ``q_path`` (6,) rad if every joint can, else
        as far toward it as the limits allow with *every* joint's velocity changed by the same
        fraction, so the joints stay in step and the coil on its line.

        Per-joint limiting (:meth:`step`) lets a saturated joint fall behind the others; on a
        path that then turns back, it overshoots while the rest follow, and the coil leaves
        its line by millimetres. Returns ``(q, qd, limited)``; when ``limited`` the caller
        slows its path down to ``q`` (the path is followed later, never left).
        """
        if self.q is None:
            raise ValueError("Follower.reset(q) must be called before step_together()")
        q_path = _vec6(q_path, "q_path")
        dt = self._dt(dt_s)
        dv = (q_path - self.q) / dt - self.qd
        scale = _common_scale(dv, self.a_max * dt)
        qd = self.qd + scale * dv
        speed_scale = _common_scale(qd, self.v_max)
        qd = qd * speed_scale
        limited = scale < 1.0 or speed_scale < 1.0
        self.q = q_path.copy() if not limited else self.q + qd * dt
        self.qd = qd
        return self.q.copy(), self.qd.copy(), limited

    def hold(self, dt_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Brake to rest at the acceleration limit (target: the current set-point)."""
        return self.step(self.q, np.zeros(6), dt_s)


class CommandSmoother:
    """Second-order low-pass of the commanded joint vector, the same for every joint.

    Commands arrive at camera rate (~30 Hz) and each carries the tracker's noise. Followed one
    by one, every joint races to its own new angle and stops (the follower is per joint), so
    between commands the coil leaves the line between them; IK also spreads a sub-millimetre
    coil change over joints that partly cancel, which makes those excursions larger than the
    change itself. Filtering the whole vector keeps every set-point a blend of commands (so the
    coil stays between them) and averages the noise, at the price of a lag of ``tau_s`` on a
    steadily moving target: the motion compensator predicts that far further ahead (its
    ``downstream_delay_ms``). This plays the part of servoJ's ``lookahead_time``, which smooths
    a real UR's set-points the same way.

    Two first-order stages of ``tau_s / 2`` each (critically damped): a command step moves the
    output with a *continuous* velocity, which the set-points carry and the arm feeds forward.
    With one stage the velocity would jump at every command, and an arm fed those jumps
    chatters.

    Parameters
    ----------
    tau_s : float
        Total lag on a ramp (s), the sum of the two stages' time constants; 0 passes commands
        through unchanged.
    dt_s : float
        Control period (s), > 0: the default step; :meth:`step` takes a shorter one (the
        driver steps at once when a command arrives between periods).
    """

    def __init__(self, tau_s: float, dt_s: float) -> None:
        if not tau_s >= 0 or not dt_s > 0:
            raise ValueError(f"tau_s must be >= 0 and dt_s > 0, got {tau_s}, {dt_s}")
        # Per stage x += alpha (u - x) lags a ramp by dt (1 - alpha) / alpha: tau / 2 each.
        self.tau_s = float(tau_s)
        self.alpha = self._alpha(dt_s)
        self.dt_s = float(dt_s)
        self.q: np.ndarray | None = None
        self._inner: np.ndarray | None = None

    def _alpha(self, dt_s: float) -> float:
        return 1.0 if self.tau_s == 0 else float(dt_s / (dt_s + 0.5 * self.tau_s))

    def reset(self, q: np.ndarray | None = None) -> None:
        """Start again at rest at ``q`` (6,) rad (the current set-point), or from the next
        command."""
        self.q = None if q is None else _vec6(q, "q").copy()
        self._inner = None if q is None else self.q.copy()

    def step(
        self, q_command: np.ndarray, dt_s: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """One more period (``dt_s`` s, default ``self.dt_s``) toward ``q_command`` (6,) rad:
        the smoothed command (6,) rad and its velocity (6,) rad/s, for the follower to feed
        forward (else it would lag a moving command by braking toward every set-point)."""
        q_command = _vec6(q_command, "q_command")
        dt = _step_s(dt_s, self.dt_s)
        alpha = self.alpha if dt_s is None else self._alpha(dt)
        if self.q is None or self._inner is None:
            self.q, self._inner = q_command.copy(), q_command.copy()
            return self.q.copy(), np.zeros(6)
        if self.alpha == 1.0:  # off: commands pass through, no velocity to speak of
            self.q, self._inner = q_command.copy(), q_command.copy()
            return self.q.copy(), np.zeros(6)
        self._inner = self._inner + alpha * (q_command - self._inner)
        step = alpha * (self._inner - self.q)
        self.q = self.q + step
        return self.q.copy(), step / dt
