"""The coil against the plan in NaviNIBS's terms, and the on-target flag with hysteresis.

The metrics follow NaviNIBS (``NaviNIBS/Navigator/Model/PoseMetrics.py``,
``PoseMetricCalculator``): the error at depth d is where the measured coil's axis meets the
plane normal to the planned axis at d below the planned centre, measured from the planned axis's
point there (d = the cortical target's depth: "target error in brain"; d = 0: "at the coil");
the depth offset is the measured centre's offset along the planned axis; the angle from the
normal is the measured axis against the planned one (the planned z is the scalp's normal);
the handle angle is the measured handle against the planned one, both projected on the plane
normal to the planned axis. NaviNIBS's coil z points out of the head; the project's coil frame
C has z toward the head, so depths here are along +z of C.

On target (NaviNIBS's defaults): on once the brain error < 1 mm, the axis within 2 deg and the
handle within 4 deg; off again only past 1.5 mm, 3 deg or 6 deg, so a coil at the edge does
not flicker.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import check_transform


@dataclass(frozen=True)
class CoilErrors:
    """The measured coil against the planned one (NaviNIBS's metrics, module docstring).

    Attributes
    ----------
    target_error_mm : float
        At the cortical target (the plane ``depth_mm`` below the planned centre).
    coil_error_mm : float
        At the coil centre (the plane through the planned centre).
    depth_offset_mm : float
        Measured centre along the planned axis, positive farther out of the head.
    angle_from_normal_deg : float
        Measured coil axis from the planned one.
    handle_angle_deg : float
        Measured handle from the planned one about the planned axis (0..180).
    """

    target_error_mm: float
    coil_error_mm: float
    depth_offset_mm: float
    angle_from_normal_deg: float
    handle_angle_deg: float


def _error_at_depth(T_plan_coil: np.ndarray, depth_m: float) -> float:
    """Distance (m) in the planned frame between the planned axis's point at ``depth_m`` and
    where the measured axis meets the plane z = ``depth_m``; inf for an axis in the plane."""
    c, z = T_plan_coil[:3, 3], T_plan_coil[:3, 2]
    if abs(z[2]) < 1e-9:
        return float("inf")
    s = (depth_m - c[2]) / z[2]
    p = c + s * z
    return float(np.hypot(p[0], p[1]))


def coil_errors(
    T_head_coil_planned: np.ndarray, T_head_coil_measured: np.ndarray, depth_mm: float
) -> CoilErrors:
    """NaviNIBS's errors of a measured coil against the planned one (both C frames).

    Parameters
    ----------
    T_head_coil_planned, T_head_coil_measured : (4, 4)
        The planned and the measured coil in the same frame (m); z toward the head, the handle
        along -x (the project's coil frame C).
    depth_mm : float
        Depth of the cortical target below the planned coil centre (mm), >= 0.

    Raises
    ------
    ValueError
        A non-rigid transform, a negative or non-finite depth.
    """
    P = check_transform(T_head_coil_planned, "T_head_coil_planned")
    M = check_transform(T_head_coil_measured, "T_head_coil_measured")
    if not np.isfinite(depth_mm) or depth_mm < 0.0:
        raise ValueError(f"depth_mm must be finite and >= 0, got {depth_mm}")
    R_pt = P[:3, :3].T
    T = np.eye(4)
    T[:3, :3] = R_pt @ M[:3, :3]
    T[:3, 3] = R_pt @ (M[:3, 3] - P[:3, 3])  # the measured coil in the planned coil's frame
    z = T[:3, 2]
    angle = float(np.degrees(np.arccos(np.clip(z[2], -1.0, 1.0))))
    # The handle (-x of C) projected on the planned plane, against the planned handle (-x).
    h = -T[:2, 0]
    handle = 180.0 if np.hypot(*h) < 1e-9 else float(np.degrees(abs(np.arctan2(h[1], -h[0]))))
    return CoilErrors(
        target_error_mm=1e3 * _error_at_depth(T, 1e-3 * depth_mm),
        coil_error_mm=1e3 * _error_at_depth(T, 0.0),
        depth_offset_mm=-1e3 * float(T[2, 3]),
        angle_from_normal_deg=angle,
        handle_angle_deg=handle,
    )


@dataclass(frozen=True)
class OnTargetLimits:
    """On below all of (``on_mm``, ``on_deg``, ``on_handle_deg``), off above any of the
    ``off_*`` (NaviNIBS's defaults)."""

    on_mm: float = 1.0
    on_deg: float = 2.0
    on_handle_deg: float = 4.0
    off_mm: float = 1.5
    off_deg: float = 3.0
    off_handle_deg: float = 6.0

    def __post_init__(self) -> None:
        for on, off, what in (
            (self.on_mm, self.off_mm, "mm"),
            (self.on_deg, self.off_deg, "deg"),
            (self.on_handle_deg, self.off_handle_deg, "handle_deg"),
        ):
            if not 0.0 < on <= off:
                raise ValueError(f"need 0 < on_{what} <= off_{what}, got {on} and {off}")


class OnTarget:
    """The on-target flag with hysteresis (module docstring); starts off."""

    def __init__(self, limits: OnTargetLimits | None = None) -> None:
        self.limits = OnTargetLimits() if limits is None else limits
        self.on = False

    def update(self, e: CoilErrors) -> bool:
        """The flag after the errors ``e`` (a non-finite error is off)."""
        lim = self.limits
        values = (e.target_error_mm, e.angle_from_normal_deg, e.handle_angle_deg)
        if not all(np.isfinite(values)):
            self.on = False
        elif self.on:
            self.on = not (
                e.target_error_mm > lim.off_mm
                or e.angle_from_normal_deg > lim.off_deg
                or e.handle_angle_deg > lim.off_handle_deg
            )
        else:
            self.on = (
                e.target_error_mm < lim.on_mm
                and e.angle_from_normal_deg < lim.on_deg
                and e.handle_angle_deg < lim.on_handle_deg
            )
        return self.on

    def reset(self) -> None:
        self.on = False
