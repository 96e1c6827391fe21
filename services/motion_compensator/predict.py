"""Head pose history and constant-velocity prediction on SE(3): coil goes where the head will be.

A pose is ``T_cam_head`` (4, 4) at a stamp (ns). Velocity is fitted by least squares over the
newest few poses: the head origin's linear velocity (m/s, camera frame) and the angular
velocity (rad/s, camera frame) of the rotation, with rotations taken relative to the newest one
so the rotation vectors stay small. The prediction moves the newest pose by that twist for the
horizon: ``R(t) = exp(omega * dt) @ R_last``, ``p(t) = p_last + v * dt``.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import rotation_from_vector, rotation_vector

__all__ = [
    "PoseHistory",
    "Velocity",
    "fit_pose",
    "fit_velocity",
    "line_weights",
    "predict",
]


@dataclass(frozen=True)
class Velocity:
    """A fitted twist: ``linear_m_s`` (3,) of the frame origin, ``angular_rad_s`` (3,), both in
    the parent frame, and ``span_s``, the time the fit covered (0 when there was one pose)."""

    linear_m_s: np.ndarray
    angular_rad_s: np.ndarray
    span_s: float


ZERO_VELOCITY = Velocity(np.zeros(3), np.zeros(3), 0.0)


def _checked_sequence(stamps_ns, Ts) -> tuple[np.ndarray, np.ndarray]:
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    Ts = np.asarray(Ts, dtype=np.float64)
    if Ts.ndim != 3 or Ts.shape[1:] != (4, 4) or Ts.shape[0] != stamps_ns.shape[0]:
        raise ValueError(f"Ts must be (N, 4, 4) with N = len(stamps_ns), got {Ts.shape}")
    if np.any(np.diff(stamps_ns) <= 0):
        raise ValueError("stamps_ns must be strictly increasing")
    return stamps_ns, Ts


def _fit_line(stamps_ns: np.ndarray, Ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares line through (position, rotation vector relative to the newest pose)
    against time (s, 0 at the newest stamp): ``coef`` (2, 6) = (slope, value at 0), and the
    newest rotation (3, 3) the rotation vectors are relative to. N >= 2 checked poses."""
    R_last = Ts[-1, :3, :3]
    y = np.empty((Ts.shape[0], 6))
    y[:, :3] = Ts[:, :3, 3]
    y[:, 3:] = rotation_vector(Ts[:, :3, :3] @ R_last.T)
    return line_weights(stamps_ns) @ y, R_last


def line_weights(stamps_ns: np.ndarray) -> np.ndarray:
    """The least-squares line fit as weights: ``W`` (2, N) such that ``W @ y`` (y (N, k)) is
    ``coef`` (2, k) = (slope per s, value at the newest stamp) of ``y ~ slope * t + value``,
    t the stamps in s from the newest; what ``np.linalg.lstsq`` of ``[t, 1]`` gives.

    The normal equations in closed form, t centred on its mean so they stay well conditioned:
    ``slope = sum((t - mean t) y) / sum((t - mean t)^2)``, ``value = mean y - slope * mean t``.
    ``stamps_ns`` (N,) int, N >= 2, not all equal. On floats: for the few poses of a window an
    SVD (lstsq) cost ~30 us, this ~5 us.
    """
    s = stamps_ns.tolist()
    last, n = s[-1], len(s)
    t = [(x - last) * 1e-9 for x in s]
    t_mean = sum(t) / n
    dt = [x - t_mean for x in t]
    sxx = sum(x * x for x in dt)
    slope = [x / sxx for x in dt]
    return np.array([slope, [1.0 / n - t_mean * w for w in slope]])


def fit_velocity(stamps_ns: np.ndarray, Ts: np.ndarray) -> Velocity:
    """Least-squares constant velocity of a pose sequence.

    Parameters
    ----------
    stamps_ns : (N,) int
        Strictly increasing stamps (ns).
    Ts : (N, 4, 4) float
        Poses ``T_parent_frame`` at those stamps.

    Returns
    -------
    Velocity
        Zero velocity when N < 2.

    Raises
    ------
    ValueError
        If shapes disagree or stamps do not increase.
    """
    stamps_ns, Ts = _checked_sequence(stamps_ns, Ts)
    if stamps_ns.shape[0] < 2:
        return ZERO_VELOCITY
    coef, _ = _fit_line(stamps_ns, Ts)
    return Velocity(coef[0, :3].copy(), coef[0, 3:].copy(), (stamps_ns[-1] - stamps_ns[0]) * 1e-9)


def fit_pose(stamps_ns: np.ndarray, Ts: np.ndarray, at_ns: int) -> np.ndarray:
    """The pose (4, 4) at ``at_ns`` of a constant-velocity line fitted to a pose sequence.

    Least squares over every pose (position, and rotation vectors relative to the newest), so
    the tracker's frame-to-frame noise averages out: over n poses the fit's error at the end
    of the window is about ``sqrt(4 / n)`` of one pose's. ``stamps_ns`` (N,) strictly
    increasing, ``Ts`` (N, 4, 4); one pose is returned as it is.
    """
    stamps_ns, Ts = _checked_sequence(stamps_ns, Ts)
    if stamps_ns.shape[0] == 0:
        raise ValueError("fit_pose needs at least one pose")
    if stamps_ns.shape[0] == 1:
        return Ts[0].copy()
    coef, R_last = _fit_line(stamps_ns, Ts)
    y = coef[1] + coef[0] * (int(at_ns) - int(stamps_ns[-1])) * 1e-9
    out = np.eye(4)
    out[:3, :3] = rotation_from_vector(y[3:]) @ R_last
    out[:3, 3] = y[:3]
    return out


def predict(T: np.ndarray, velocity: Velocity, horizon_s: float) -> np.ndarray:
    """Move pose ``T`` (4, 4) forward by ``horizon_s`` seconds at constant ``velocity``."""
    out = np.eye(4)
    out[:3, :3] = rotation_from_vector(velocity.angular_rad_s * horizon_s) @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + velocity.linear_m_s * horizon_s
    return out


class PoseHistory:
    """The newest poses of a moving frame with their stamps (a short ring, oldest dropped).

    Parameters
    ----------
    keep_ns : int
        Poses older than the newest by more than this are dropped (ns).
    """

    def __init__(self, keep_ns: int = 2_000_000_000) -> None:
        if keep_ns <= 0:
            raise ValueError(f"keep_ns must be > 0, got {keep_ns}")
        self.keep_ns = int(keep_ns)
        self._items: collections.deque[tuple[int, np.ndarray]] = collections.deque()

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        self._items.clear()

    def append(self, stamp_ns: int, T: np.ndarray) -> bool:
        """Add a pose; one not newer than the newest is ignored (returns False)."""
        if self._items and stamp_ns <= self._items[-1][0]:
            return False
        self._items.append((int(stamp_ns), np.array(T, dtype=np.float64)))
        while self._items and self._items[0][0] < stamp_ns - self.keep_ns:
            self._items.popleft()
        return True

    def newest(self) -> tuple[int, np.ndarray] | None:
        return self._items[-1] if self._items else None

    def nearest(self, stamp_ns: int) -> tuple[int, np.ndarray] | None:
        """The stored (stamp_ns, T) closest in time to ``stamp_ns``, or None when empty."""
        if not self._items:
            return None
        return min(self._items, key=lambda item: abs(item[0] - stamp_ns))

    @staticmethod
    def _after_last_gap(items: list, max_gap_ns: int) -> list:
        """``items`` after the newest gap longer than ``max_gap_ns`` (a lost stretch breaks
        the sequence: poses before it say nothing about the motion after it)."""
        for i in range(len(items) - 1, 0, -1):
            if items[i][0] - items[i - 1][0] > max_gap_ns:
                return items[i:]
        return items

    def between(self, start_ns: int, end_ns: int, max_gap_ns: int) -> list[tuple[int, np.ndarray]]:
        """The stored (stamp_ns, T) with ``start_ns <= stamp_ns <= end_ns``, oldest first, cut
        at the newest gap > ``max_gap_ns``."""
        items = [item for item in self._items if start_ns <= item[0] <= end_ns]
        return self._after_last_gap(items, max_gap_ns)

    def velocity(self, window: int, max_gap_ns: int) -> Velocity:
        """Fitted velocity of the newest ``window`` poses, after the newest gap > ``max_gap_ns``."""
        n = min(max(window, 1), len(self._items))
        # Indexed from the end (a deque's ends are O(1)): not a copy of the whole history.
        items = self._after_last_gap([self._items[i] for i in range(-n, 0)], max_gap_ns)
        if len(items) < 2:
            return ZERO_VELOCITY
        return fit_velocity(np.array([s for s, _ in items]), np.stack([T for _, T in items]))
