"""A compliant scalp: skin and muscle over bone, pressed by the coil, and the wrench it returns.

The rigid head mesh is the undeformed skin. Where the coil's face goes below it by ``depth``
(the deepest coil sample point, along the surface normal), the scalp pushes back along the
normal with a Kelvin-Voigt law, linear while the soft layer lasts and bone-stiff beyond it::

    F = k * min(depth, thickness) + k_bone * max(0, depth - thickness) + c * d(depth)/dt,  F >= 0

Defaults: ``k = 1.0 N/mm`` (3 N at 3 mm: the scalp over the skull yields a few millimetres at a
few newtons under a coil-sized indenter), ``c = 20 N s/m`` (a 10 mm/s push adds 0.2 N),
``thickness = 6 mm`` (scalp and temporal muscle over C3), ``k_bone = 50 N/mm``. The head and
the arm move as the simulator says: the force does not move either (a position-controlled UR
holds its pose against a few newtons; the head is driven by its profile), it is only measured.
No friction: the tangential force is the normal's tilt only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import invert


@dataclass(frozen=True)
class ScalpModel:
    """Stiffness and damping of the scalp under the coil.

    Attributes
    ----------
    stiffness_n_m : float
        Soft-layer stiffness (N/m).
    damping_n_s_m : float
        Damping (N s/m), on the rate the depth grows.
    thickness_m : float
        Soft layer over the bone (m); deeper, ``bone_stiffness_n_m`` holds.
    bone_stiffness_n_m : float
        Stiffness past the soft layer (N/m).
    """

    stiffness_n_m: float = 1000.0
    damping_n_s_m: float = 20.0
    thickness_m: float = 0.006
    bone_stiffness_n_m: float = 50000.0

    def __post_init__(self) -> None:
        for name in ("stiffness_n_m", "damping_n_s_m", "thickness_m", "bone_stiffness_n_m"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"ScalpModel.{name} must be finite and >= 0, got {value}")

    def force_n(self, depth_m: float, rate_m_s: float) -> float:
        """Normal force (N, >= 0) at indentation ``depth_m`` (m, > 0 inside) growing at
        ``rate_m_s`` (m/s). Zero out of contact; the skin pushes, never pulls."""
        if depth_m <= 0.0:
            return 0.0
        soft = self.stiffness_n_m * min(depth_m, self.thickness_m)
        bone = self.bone_stiffness_n_m * max(0.0, depth_m - self.thickness_m)
        return max(0.0, soft + bone + self.damping_n_s_m * rate_m_s)


@dataclass(frozen=True)
class ContactWrench:
    """The scalp's push on the coil at one instant.

    Attributes
    ----------
    depth_m : float
        Indentation of the deepest coil point (m, <= 0: no contact, then minus the clearance).
    normal_force_n : float
        Magnitude of the push (N).
    wrench_flange : (6,) ndarray
        Force (N) and torque about the flange origin (N m), flange frame.
    wrench_tool : (6,) ndarray
        The same in the coil frame, torque about the coil origin.
    """

    depth_m: float
    normal_force_n: float
    wrench_flange: np.ndarray
    wrench_tool: np.ndarray

    @property
    def contact(self) -> bool:
        return self.depth_m > 0.0

    @property
    def axial_force_n(self) -> float:
        """The push along the coil's -z (N): what a force loop along the coil axis holds."""
        return -float(self.wrench_tool[2])


class ScalpContact:
    """Contact wrench of the coil on a compliant scalp, with the depth rate for damping.

    Parameters
    ----------
    model : ScalpModel
    distance : callable
        Signed distance (m, < 0 inside) of points (n, 3) in the head frame to the skin.
    coil_points : (N, 3) ndarray
        Coil face and rim samples in the coil frame (m).
    """

    def __init__(self, model: ScalpModel, distance, coil_points: np.ndarray) -> None:
        self.model = model
        self.distance = distance
        points = np.asarray(coil_points, dtype=np.float64)
        # The face (z = 0) touches first; the rims behind it only past a ~40 deg tilt.
        self.coil_points = points[points[:, 2] > -1e-9]
        self._last: tuple[float, float, float] | None = None  # (t_s, depth_m, rate_m_s)
        self._deepest = 0  # index of the deepest point last time: its normal is sampled

    def wrench(
        self,
        T_base_head: np.ndarray,
        T_base_flange: np.ndarray,
        T_flange_coil: np.ndarray,
        t_s: float,
    ) -> ContactWrench:
        """The scalp's wrench on the coil with the head and flange at these poses (4, 4) at
        time ``t_s`` (s; the depth rate is taken from the previous call)."""
        T_base_coil = T_base_flange @ T_flange_coil
        T_head_coil = invert(T_base_head) @ T_base_coil
        p = self.coil_points @ T_head_coil[:3, :3].T + T_head_coil[:3, 3]
        # One distance call: the face samples, then the last deepest point's six neighbours
        # (the deepest point moves slowly; its normal is the push's direction).
        offsets = p[self._deepest] + _STENCIL
        sd = self.distance(np.vstack([p, offsets]))
        sd, around = sd[: len(p)], sd[len(p) :]
        i = int(np.argmin(sd))
        depth = -float(sd[i])
        rate = 0.0
        if self._last is not None and t_s > self._last[0]:
            rate = (depth - max(self._last[1], 0.0)) / (t_s - self._last[0])
        elif self._last is not None and t_s == self._last[0]:
            # Asked again at the same instant (no arm period passed): the rate holds; a
            # damping force dropping out between two periods read as a jump of c * rate.
            rate = self._last[2]
        self._last = (t_s, depth, rate)
        force = self.model.force_n(depth, rate)
        if force <= 0.0:
            self._deepest = i
            return ContactWrench(depth, 0.0, np.zeros(6), np.zeros(6))
        if i != self._deepest:
            self._deepest = i
            around = self.distance(p[i] + _STENCIL)
        g = around[:3] - around[3:]
        norm = float(np.sqrt(g @ g))
        normal_head = g / norm if norm > 0 else T_head_coil[:3, 2] * -1.0
        f_base = force * (T_base_head[:3, :3] @ normal_head)
        p_base = T_base_head[:3, :3] @ p[i] + T_base_head[:3, 3]
        return ContactWrench(
            depth,
            force,
            _wrench_in(T_base_flange, f_base, p_base),
            _wrench_in(T_base_coil, f_base, p_base),
        )


#: Central-difference stencil (6, 3) for the skin's normal, m.
_STENCIL = np.vstack([np.eye(3), -np.eye(3)]) * 0.0015


def _wrench_in(T_base_frame: np.ndarray, f_base: np.ndarray, p_base: np.ndarray) -> np.ndarray:
    """Force ``f_base`` (3,) N applied at ``p_base`` (3,) m, as (force, torque about the frame's
    origin) (6,) in the frame ``T_base_frame`` (4, 4)."""
    R = T_base_frame[:3, :3]
    r = p_base - T_base_frame[:3, 3]
    torque_base = np.array(
        [
            r[1] * f_base[2] - r[2] * f_base[1],
            r[2] * f_base[0] - r[0] * f_base[2],
            r[0] * f_base[1] - r[1] * f_base[0],
        ]
    )
    return np.concatenate([R.T @ f_base, R.T @ torque_base])
