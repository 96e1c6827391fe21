"""Safety gates on head poses and coil goals, an ellipsoid head model, a once-per-transition latch.

Every gate is a pure function that returns ``None`` when the input may be acted on, or a
:class:`Verdict` (a ``SafetyEvent`` kind plus a human-readable detail) when motion must hold.
The refusal and latch types live in :mod:`tmsbot.services.safety_types` (the robot-driver uses
them too) and are re-exported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tmsbot.schemas.geometry import (
    invert,
    rotation_angle_rad,
    rotation_from_vector,
    rotation_vector,
)
from tmsbot.services.safety_types import SafetyLatch, Transition, Verdict

__all__ = [
    "HeadModel",
    "SafetyLatch",
    "Transition",
    "Verdict",
    "gate_age",
    "gate_lost",
    "gate_proximity",
    "gate_speed",
    "gate_step",
    "gate_workspace",
    "proximity_reference_m",
]


@dataclass(frozen=True)
class HeadModel:
    """An ellipsoid around the head: ``semi_axes_m`` (3,) along the head frame's x, y, z about
    ``centre_m`` (3,) (head frame, metres).

    Distances are radial: along the ray from the centre through the point, the signed distance
    from the ellipsoid surface (negative inside). For a near-sphere this is close to the
    Euclidean distance, and it is exact at the surface, which is all a gate needs.
    """

    semi_axes_m: np.ndarray
    centre_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("semi_axes_m", "centre_m"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"HeadModel.{name} must be 3 finite numbers, got {arr!r}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if np.any(self.semi_axes_m <= 0):
            raise ValueError(f"HeadModel.semi_axes_m must be > 0, got {self.semi_axes_m}")
        # Plain floats for :meth:`point_distance_m` (not fields: equality and repr unchanged).
        object.__setattr__(self, "_centre", tuple(self.centre_m.tolist()))
        object.__setattr__(self, "_inverse_axes", tuple((1.0 / self.semi_axes_m).tolist()))

    def inflated(self, margin_m: float) -> HeadModel:
        """The same ellipsoid grown by ``margin_m`` along every axis."""
        return HeadModel(self.semi_axes_m + margin_m, self.centre_m)

    def surface_radius_m(self, directions: np.ndarray) -> np.ndarray:
        """Distance (m) from the centre to the surface along unit ``directions`` (..., 3)."""
        u = np.asarray(directions, dtype=np.float64)
        return 1.0 / np.sqrt(np.sum((u / self.semi_axes_m) ** 2, axis=-1))

    def distance_m(self, points_head: np.ndarray) -> np.ndarray:
        """Signed radial distance (m) of ``points_head`` (..., 3) from the surface (< 0 inside)."""
        d = np.asarray(points_head, dtype=np.float64) - self.centre_m
        r = np.linalg.norm(d, axis=-1)
        safe = np.where(r[..., None] > 1e-12, d / np.maximum(r, 1e-12)[..., None], [1.0, 0, 0])
        out = r - self.surface_radius_m(safe)
        return np.where(r > 1e-12, out, -float(self.semi_axes_m.min()))

    def point_distance_m(self, point_head: np.ndarray) -> float:
        """:meth:`distance_m` of one point (3,) (head frame, m), as a float: the same formula
        on plain floats, ~10x faster than the array version (3 calls a goal)."""
        x, y, z = np.asarray(point_head, dtype=np.float64).tolist()
        cx, cy, cz = self._centre
        dx, dy, dz = x - cx, y - cy, z - cz
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        if not r > 1e-12:
            return -float(self.semi_axes_m.min())
        ix, iy, iz = self._inverse_axes
        ux, uy, uz = dx / r * ix, dy / r * iy, dz / r * iz
        return r - 1.0 / math.sqrt(ux * ux + uy * uy + uz * uz)


def gate_age(stamp_ns: int, now_ns: int, max_age_ns: int) -> Verdict | None:
    """Refuse data measured more than ``max_age_ns`` before ``now_ns`` (kind ``stale``)."""
    age_ns = now_ns - stamp_ns
    if age_ns > max_age_ns:
        return Verdict("stale", f"{age_ns / 1e6:.0f} ms old > {max_age_ns / 1e6:.0f} ms")
    return None


def gate_lost(state: str) -> Verdict | None:
    """Refuse a head pose that is not ``TRACKING`` (kind ``lost``)."""
    if state != "TRACKING":
        return Verdict("lost", f"head tracker state {state}")
    return None


def gate_speed(
    T_prev: np.ndarray,
    stamp_prev_ns: int,
    T: np.ndarray,
    stamp_ns: int,
    max_speed_m_s: float,
    max_speed_rad_s: float,
) -> Verdict | None:
    """Refuse a head moving faster than allowed between two consecutive poses (kind ``speed``).

    Parameters
    ----------
    T_prev, T : (4, 4)
        Consecutive head poses (any fixed parent frame), metres.
    stamp_prev_ns, stamp_ns : int
        Their stamps; ``stamp_ns`` must be later.
    max_speed_m_s, max_speed_rad_s : float
        Limits on the head origin's speed and on the angular speed.
    """
    dt_s = (stamp_ns - stamp_prev_ns) * 1e-9
    if dt_s <= 0:
        raise ValueError(f"stamp_ns must be after stamp_prev_ns, got dt = {dt_s} s")
    v = math.dist(T[:3, 3].tolist(), T_prev[:3, 3].tolist()) / dt_s
    w = rotation_angle_rad(T[:3, :3] @ T_prev[:3, :3].T) / dt_s
    if v > max_speed_m_s:
        return Verdict("speed", f"head at {v * 1e3:.0f} mm/s > {max_speed_m_s * 1e3:.0f} mm/s")
    if w > max_speed_rad_s:
        return Verdict(
            "speed",
            f"head at {np.degrees(w):.0f} deg/s > {np.degrees(max_speed_rad_s):.0f} deg/s",
        )
    return None


def gate_workspace(T_base_coil: np.ndarray, lower_m: np.ndarray, upper_m: np.ndarray):
    """Refuse a coil position outside the axis-aligned box [lower_m, upper_m] (base frame, m)."""
    p = T_base_coil[:3, 3]
    outside = np.nonzero((p < lower_m) | (p > upper_m))[0]
    if outside.size:
        i = int(outside[0])
        return Verdict(
            "workspace",
            f"coil {'xyz'[i]} = {p[i]:.3f} m outside [{lower_m[i]:.3f}, {upper_m[i]:.3f}]",
        )
    return None


def proximity_reference_m(head: HeadModel, T_head_target: np.ndarray, min_clearance_m: float):
    """The smallest allowed coil distance (m) from the head model for this target.

    ``min(distance of the target itself, min_clearance_m)``: the taught target is always
    allowed (a coil taught touching the scalp sits inside any ellipsoid that covers the whole
    head), and a goal deeper into the head than the target is not.
    """
    return min(head.point_distance_m(T_head_target[:3, 3]), float(min_clearance_m))


def gate_proximity(
    T_head_coil: np.ndarray,
    head: HeadModel,
    reference_m: float,
    tolerance_m: float,
    from_m: float | None = None,
) -> Verdict | None:
    """Refuse a coil pose (head frame) closer to the head than ``reference_m - tolerance_m``.

    Parameters
    ----------
    T_head_coil : (4, 4)
        The goal in the (measured) head frame.
    head : HeadModel
    reference_m : float
        From :func:`proximity_reference_m`.
    tolerance_m : float
        Slack for tracker noise and prediction (m).
    from_m : float, optional
        The coil's present distance from the head model (m). A goal that is no deeper than the
        coil already is moves it out (or keeps it), which is never refused: a coil the head has
        come into must be able to back away, not be frozen there.
    """
    d = head.point_distance_m(T_head_coil[:3, 3])
    if from_m is not None and d >= from_m:
        return None
    if d < reference_m - tolerance_m:
        return Verdict(
            "proximity",
            f"coil {d * 1e3:.1f} mm from head model, allowed >= "
            f"{(reference_m - tolerance_m) * 1e3:.1f} mm",
        )
    return None


def gate_step(
    T_ref: np.ndarray, T_goal: np.ndarray, max_step_m: float, max_step_rad: float
) -> Verdict | None:
    """Refuse a goal further than the step limit from the reference pose (kind ``step``)."""
    delta = invert(T_ref) @ T_goal
    d = math.hypot(*delta[:3, 3].tolist())
    a = rotation_angle_rad(delta[:3, :3])
    if d > max_step_m:
        return Verdict("step", f"goal jumps {d * 1e3:.1f} mm > {max_step_m * 1e3:.1f} mm")
    if a > max_step_rad:
        return Verdict(
            "step", f"goal turns {np.degrees(a):.1f} deg > {np.degrees(max_step_rad):.1f} deg"
        )
    return None


def limit_step(
    T_ref: np.ndarray, T_goal: np.ndarray, max_step_m: float, max_step_rad: float
) -> np.ndarray:
    """``T_goal`` moved back toward ``T_ref`` so it is at most ``max_step_m`` / ``max_step_rad``
    away (translation interpolated, rotation slerped by the same fraction).

    The coil's speed limit: after a hold the loop catches up with the head at this speed
    instead of at the arm's joint limits. Returns ``T_goal`` itself when within the limits.
    """
    delta = invert(T_ref) @ T_goal
    d = math.hypot(*delta[:3, 3].tolist())
    a = rotation_angle_rad(delta[:3, :3])
    fraction = min(1.0, max_step_m / d if d > 0 else 1.0, max_step_rad / a if a > 0 else 1.0)
    if fraction >= 1.0:
        return T_goal
    step = np.eye(4)
    step[:3, :3] = rotation_from_vector(fraction * rotation_vector(delta[:3, :3]))
    step[:3, 3] = fraction * delta[:3, 3]
    return T_ref @ step
