"""Approach paths in the head frame: from the coil's start pose to the target, clear of the head.

The path (all poses ``T_head_coil``, metres) is: out along the start pose's coil axis until clear
of the inflated head model (if the start is inside it), then straight segments that stay
outside the inflated ellipsoid (a blocked segment is split at a via point pushed out radially,
recursively), to a pre-target pose ``standoff_m`` out along the target's coil axis, then in
along that axis to the target. The coil frame's +z points out of the coil face toward the head,
so "out" is -z. Each segment is time-scaled by a trapezoidal (LSPB) profile that respects the
linear and angular speed and acceleration limits together and stops at every waypoint.
Because the path lives in the head frame, a moving head carries the path along with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import (
    check_transform,
    rotation_angle_rad,
    rotation_from_vector,
    rotation_vector,
)
from tmsbot.services.motion_compensator.config import MotionCompensatorSettings
from tmsbot.services.motion_compensator.safety import HeadModel

__all__ = [
    "ApproachPath",
    "Limits",
    "lspb",
    "path_clearance_m",
    "plan_approach",
    "plan_rejoin",
    "plan_retreat",
]

#: Spacing (m) of the points at which a segment is checked against the head model.
CHECK_STEP_M = 0.002
#: How far (m) out along the coil axis the planner searches for a pose clear of the head.
MAX_STANDOFF_M = 0.40


@dataclass(frozen=True)
class Limits:
    """Speed and acceleration limits of the coil: m/s, rad/s, m/s^2, rad/s^2 (all > 0).

    No defaults of its own: :meth:`from_settings` (the compensator's ``approach_*``).
    """

    speed_m_s: float
    speed_rad_s: float
    acc_m_s2: float
    acc_rad_s2: float

    @classmethod
    def from_settings(cls, s: MotionCompensatorSettings | None = None) -> Limits:
        """The approach limits of settings ``s`` (the service's defaults when None)."""
        s = s if s is not None else MotionCompensatorSettings()
        return cls(
            s.approach_speed_m_s,
            float(np.radians(s.approach_speed_deg_s)),
            s.approach_acc_m_s2,
            float(np.radians(s.approach_acc_deg_s2)),
        )

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "speed_rad_s", "acc_m_s2", "acc_rad_s2"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"Limits.{name} must be finite and > 0, got {value}")


def lspb(distance: float, speed: float, acc: float) -> tuple[float, float, float]:
    """Trapezoidal profile over ``distance`` (any unit) with peak ``speed`` and ``acc``.

    Returns
    -------
    (t_acc_s, duration_s, peak_speed)
        Time spent accelerating, total time, and the speed reached (triangular profile when the
        distance is too short to reach ``speed``).
    """
    if distance <= 0:
        return 0.0, 0.0, 0.0
    if distance >= speed * speed / acc:
        t_acc = speed / acc
        return t_acc, distance / speed + t_acc, speed
    t_acc = float(np.sqrt(distance / acc))
    return t_acc, 2.0 * t_acc, acc * t_acc


def _lspb_position(t: float, t_acc: float, duration: float, peak: float) -> float:
    """Fraction of the segment (0..1) covered at time t of a unit-distance LSPB profile."""
    if duration <= 0 or t >= duration:
        return 1.0
    if t <= 0:
        return 0.0
    acc = peak / t_acc
    if t < t_acc:
        return 0.5 * acc * t * t
    if t <= duration - t_acc:
        return 0.5 * acc * t_acc * t_acc + peak * (t - t_acc)
    return 1.0 - 0.5 * acc * (duration - t) ** 2


def _interpolate(A: np.ndarray, B: np.ndarray, s: float) -> np.ndarray:
    """Pose a fraction ``s`` of the way from A to B: straight line and geodesic rotation."""
    T = np.eye(4)
    T[:3, 3] = (1.0 - s) * A[:3, 3] + s * B[:3, 3]
    rotvec = rotation_vector(A[:3, :3].T @ B[:3, :3])
    T[:3, :3] = A[:3, :3] @ rotation_from_vector(s * rotvec)
    return T


def _along_axis(T: np.ndarray, out_m: float) -> np.ndarray:
    """Pose ``out_m`` metres back along the coil axis (-z of the coil frame)."""
    shifted = T.copy()
    shifted[:3, 3] = T[:3, 3] - out_m * T[:3, 2]
    return shifted


def _segment_points(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(K, 3) points along the straight segment A -> B, at most CHECK_STEP_M apart."""
    length = float(np.linalg.norm(B[:3, 3] - A[:3, 3]))
    n = max(2, int(np.ceil(length / CHECK_STEP_M)) + 1)
    s = np.linspace(0.0, 1.0, n)[:, None]
    return (1.0 - s) * A[:3, 3] + s * B[:3, 3]


def _clear_out_along_axis(T: np.ndarray, inflated: HeadModel, at_least_m: float) -> float:
    """Smallest distance >= at_least_m back along T's coil axis that is outside ``inflated``."""
    for out_m in np.arange(at_least_m, MAX_STANDOFF_M + 1e-9, 0.005):
        if inflated.distance_m(_along_axis(T, out_m)[:3, 3]) > 0:
            return float(out_m)
    raise ValueError(
        f"no pose within {MAX_STANDOFF_M} m out along the coil axis is clear of the head model"
    )


def _route(A: np.ndarray, B: np.ndarray, inflated: HeadModel, detour_m: float, depth: int):
    """Waypoints after A (ending with B) whose straight segments stay outside ``inflated``."""
    if np.all(inflated.distance_m(_segment_points(A, B)) > 0):
        return [B]
    if depth == 0:
        raise ValueError("no clear path around the head model (too many detours)")
    mid = 0.5 * (A[:3, 3] + B[:3, 3]) - inflated.centre_m
    if np.linalg.norm(mid) < 1e-6:  # A and B on opposite sides: go round perpendicular to AB
        ab = B[:3, 3] - A[:3, 3]
        mid = np.cross(ab, [0.0, 0.0, 1.0])
        if np.linalg.norm(mid) < 1e-9:
            mid = np.cross(ab, [1.0, 0.0, 0.0])
    u = mid / np.linalg.norm(mid)
    via = _interpolate(A, B, 0.5)
    via[:3, 3] = inflated.centre_m + u * (float(inflated.surface_radius_m(u)) + detour_m)
    return _route(A, via, inflated, detour_m, depth - 1) + _route(
        via, B, inflated, detour_m, depth - 1
    )


@dataclass(frozen=True)
class ApproachPath:
    """A time-parameterised path of coil poses in the head frame.

    Attributes
    ----------
    waypoints : (K, 4, 4)
        Poses ``T_head_coil`` the path stops at, first the start, last the end.
    profiles : (K - 1, 3)
        Per segment: acceleration time (s), duration (s) and peak speed (fraction of the
        segment per second) of its LSPB profile.
    """

    waypoints: np.ndarray
    profiles: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.profiles[:, 1].sum()) if len(self.profiles) else 0.0

    def pose_at(self, t_s: float) -> np.ndarray:
        """Pose (4, 4) at time ``t_s`` (clamped to the path's start and end)."""
        for i, (t_acc, duration, peak) in enumerate(self.profiles):
            if t_s < duration:
                s = _lspb_position(t_s, t_acc, duration, peak)
                return _interpolate(self.waypoints[i], self.waypoints[i + 1], s)
            t_s -= duration
        return self.waypoints[-1].copy()

    def sample(self, dt_s: float) -> np.ndarray:
        """(N, 4, 4) poses every ``dt_s`` seconds, end included."""
        times = np.append(np.arange(0.0, self.duration_s, dt_s), self.duration_s)
        return np.stack([self.pose_at(t) for t in times])


def _timed(waypoints: list[np.ndarray], limits: Limits) -> ApproachPath:
    kept = [waypoints[0]]
    for T in waypoints[1:]:
        d = np.linalg.norm(T[:3, 3] - kept[-1][:3, 3])
        a = rotation_angle_rad(kept[-1][:3, :3].T @ T[:3, :3])
        if d > 1e-9 or a > 1e-9:
            kept.append(T)
    profiles = []
    for A, B in zip(kept[:-1], kept[1:], strict=True):
        d = float(np.linalg.norm(B[:3, 3] - A[:3, 3]))
        a = rotation_angle_rad(A[:3, :3].T @ B[:3, :3])
        # Unit-distance profile synchronising translation and rotation: the slower one rules.
        speed = min(limits.speed_m_s / max(d, 1e-12), limits.speed_rad_s / max(a, 1e-12))
        acc = min(limits.acc_m_s2 / max(d, 1e-12), limits.acc_rad_s2 / max(a, 1e-12))
        profiles.append(lspb(1.0, speed, acc))
    return ApproachPath(np.stack(kept), np.array(profiles, dtype=np.float64).reshape(-1, 3))


def plan_approach(
    T_head_start: np.ndarray,
    T_head_target: np.ndarray,
    head: HeadModel,
    margin_m: float = 0.02,
    standoff_m: float = 0.09,
    limits: Limits | None = None,
    max_detours: int = 4,
) -> ApproachPath:
    """Plan a path from the coil's current pose to the target that keeps clear of the head.

    Parameters
    ----------
    T_head_start, T_head_target : (4, 4)
        Start and target coil poses in the head frame (m).
    head : HeadModel
        Ellipsoid around the head.
    margin_m : float
        The path keeps outside ``head.inflated(margin_m)`` except on its first leg (out along
        the start's coil axis, never deeper than the start) and its last (in along the
        target's coil axis, never deeper than the target).
    standoff_m : float
        Distance of the pre-target pose out along the target's coil axis (grown if that is
        not clear of the inflated model).
    limits : Limits, optional
        Speed and acceleration limits; the service's default settings' when None.
    max_detours : int
        Recursion depth of via points around the head.

    Returns
    -------
    ApproachPath
        Its last waypoint is exactly ``T_head_target``.

    Raises
    ------
    ValueError
        Bad transforms or margins; no clear pose along an axis; the last leg would go deeper
        than the target; no route round the head.
    """
    T_start = check_transform(T_head_start, "T_head_start")
    T_target = check_transform(T_head_target, "T_head_target")
    if margin_m < 0 or standoff_m <= 0:
        raise ValueError(f"margin_m must be >= 0 and standoff_m > 0, got {margin_m}, {standoff_m}")
    limits = limits or Limits.from_settings()
    inflated = head.inflated(margin_m)
    detour_m = max(0.25 * standoff_m, 0.01)

    waypoints = [T_start]
    if inflated.distance_m(T_start[:3, 3]) <= 0:
        exit_pose = _along_axis(T_start, _clear_out_along_axis(T_start, inflated, 0.005))
        _check_leg(T_start, exit_pose, head, "first leg (out along the start's coil axis)")
        waypoints.append(exit_pose)
    pre = _along_axis(T_target, _clear_out_along_axis(T_target, inflated, standoff_m))
    _check_leg(T_target, pre, head, "last leg (in along the target's coil axis)")
    waypoints += _route(waypoints[-1], pre, inflated, detour_m, max_detours)
    waypoints.append(T_target)
    return _timed(waypoints, limits)


def plan_rejoin(
    T_head_start: np.ndarray,
    T_head_target: np.ndarray,
    head: HeadModel,
    margin_m: float = 0.02,
    standoff_m: float = 0.09,
    limits: Limits | None = None,
    max_dip_m: float = 0.001,
) -> tuple[ApproachPath, bool]:
    """A path back to the target from a held coil near it (after a pause the head moved on).

    The straight chord from the start to the target (one LSPB segment, translation and
    rotation together) when no point of it comes closer to the head model than the nearer of
    its two ends less ``max_dip_m``: the coil then never goes where neither the hold nor the
    target put it. Otherwise the route of :func:`plan_approach` (out, round by the standoff
    pose, in along the target's axis).

    Parameters
    ----------
    T_head_start, T_head_target : (4, 4)
        The held coil and the target in the head frame (m).
    head, margin_m, standoff_m, limits
        As :func:`plan_approach`.
    max_dip_m : float
        How much deeper (m) than its shallower end the chord may pass.

    Returns
    -------
    (ApproachPath, bool)
        The path (its last waypoint exactly ``T_head_target``) and whether it is the direct
        chord.

    Raises
    ------
    ValueError
        As :func:`plan_approach`, or ``max_dip_m`` < 0.
    """
    T_start = check_transform(T_head_start, "T_head_start")
    T_target = check_transform(T_head_target, "T_head_target")
    if not max_dip_m >= 0:
        raise ValueError(f"max_dip_m must be >= 0, got {max_dip_m}")
    limits = limits or Limits.from_settings()
    d = head.distance_m(_segment_points(T_start, T_target))
    if d.min() >= min(d[0], d[-1]) - max_dip_m:
        return _timed([T_start, T_target], limits), True
    return plan_approach(T_start, T_target, head, margin_m, standoff_m, limits), False


def plan_retreat(
    T_head_start: np.ndarray,
    head: HeadModel,
    margin_m: float = 0.02,
    standoff_m: float = 0.09,
    limits: Limits | None = None,
) -> ApproachPath:
    """A path straight out along the coil axis to ``standoff_m`` clear of the inflated model.

    Raises
    ------
    ValueError
        As :func:`plan_approach`.
    """
    T_start = check_transform(T_head_start, "T_head_start")
    limits = limits or Limits.from_settings()
    inflated = head.inflated(margin_m)
    out_m = _clear_out_along_axis(T_start, inflated, 0.0) + standoff_m
    end = _along_axis(T_start, out_m)
    _check_leg(T_start, end, head, "retreat (out along the coil axis)")
    return _timed([T_start, end], limits)


def _check_leg(T_inner: np.ndarray, T_outer: np.ndarray, head: HeadModel, what: str) -> None:
    """An axis leg must never be deeper in the head model than its inner end."""
    d = head.distance_m(_segment_points(T_inner, T_outer))
    if np.any(d < d[0] - 1e-9):
        raise ValueError(
            f"the {what} goes {1e3 * (d[0] - d.min()):.1f} mm deeper into the head model "
            "than its inner end; the coil axis must point into the head"
        )


def path_clearance_m(path: ApproachPath, head: HeadModel, dt_s: float = 0.01) -> np.ndarray:
    """Signed distances (m) of the path's positions sampled every ``dt_s`` from ``head``."""
    return head.distance_m(path.sample(dt_s)[:, :3, 3])
