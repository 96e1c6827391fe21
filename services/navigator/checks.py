"""Checks every imported coil target passes before anything moves: a rigid, right-handed 4x4
(a shear once warped coils in SimNIBS), millimetres, the coil on the scalp with z into the head,
its face and rims clear of the scalp, and the side of the head its name or the planner declares.

Targets are SimNIBS ``matsimnibs``: columns x, y, z (unit axes; z into the head, y along the
handle) and the coil centre (mm) in the T1's world coordinates (RAS). A refusal raises
``TargetRefusedError`` (a ValueError) whose message says what was wrong and the likely cause.
"""

from __future__ import annotations

import re

import numpy as np

from tmsbot.schemas.geometry import project_to_so3
from tmsbot.services.navigator.head_model import ScalpSurface

#: Largest |R^T R - I| accepted as rounding: files print 4-17 digits (Brainsight 4 decimals give
#: ~2e-4); a rotation inside it is re-orthonormalised, anything past it is a shear or a scale.
ORTHONORMAL_TOL = 2e-3
#: Farthest the coil centre may be from the scalp (mm): the coil's offset for hair and casing is
#: 0-20 mm in every navigator; 40 mm is a target made for another head or space.
MAX_SCALP_DISTANCE_MM = 40.0
#: A target this close to the midline (mm) belongs to neither side.
MIDLINE_MM = 5.0
#: The coil's z must be within this angle of the scalp's inward normal (deg).
MAX_NORMAL_ANGLE_DEG = 60.0
#: The coil's face and rims must stay this far off the MRI's scalp (mm): ~3x the head
#: tracker's error at the coil (0.7-1 mm RMS at nominal noise). The long_narrow head's C3 plan
#: left a rim 1.6 mm off and it touched as tracking began.
MIN_COIL_CLEARANCE_MM = 3.0


class TargetRefusedError(ValueError):
    """A planned target that is refused: the message says why."""


def check_rigid(M: object, name: str = "target") -> np.ndarray:
    """A (4, 4) rigid, right-handed coil pose, re-orthonormalised within rounding.

    Raises
    ------
    TargetRefusedError
        Wrong shape, non-finite, a last row other than (0, 0, 0, 1), a shear or scale (not
        orthonormal past ``ORTHONORMAL_TOL``), or a reflection (det < 0: mirrored).
    """
    A = np.asarray(M, dtype=np.float64)
    if A.shape != (4, 4):
        raise TargetRefusedError(f"{name}: a coil pose must be (4, 4), got {A.shape}")
    if not np.all(np.isfinite(A)):
        raise TargetRefusedError(f"{name}: the coil pose has NaN or inf entries")
    if np.abs(A[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
        raise TargetRefusedError(f"{name}: the last row must be (0, 0, 0, 1), got {A[3].tolist()}")
    R = A[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > ORTHONORMAL_TOL:
        raise TargetRefusedError(
            f"{name}: the coil axes are not orthonormal (max |R^T R - I| = {err:.3g} > "
            f"{ORTHONORMAL_TOL:g}): a shear or scale, which would warp the coil; the file is "
            "not a rigid coil pose"
        )
    if np.linalg.det(R) < 0.0:
        raise TargetRefusedError(
            f"{name}: the coil axes are mirrored (det = {np.linalg.det(R):.3f}, a reflection): "
            "one axis flipped, e.g. LPS read as RAS on one axis or a left-handed coil convention"
        )
    out = A.copy()
    out[:3, :3] = project_to_so3(R)
    return out


def check_on_scalp(M: np.ndarray, scalp: ScalpSurface, name: str = "target") -> float:
    """Distance (mm) from the coil centre to the scalp; refuse a target off the head.

    The message tells metres or centimetres apart from another space: a centre that lands on
    the scalp once scaled by 1000 (or 10) was written in metres (or cm).

    Raises
    ------
    TargetRefusedError
        The centre is more than ``MAX_SCALP_DISTANCE_MM`` from the scalp.
    """
    c = np.asarray(M, dtype=np.float64)[:3, 3]
    _, d = scalp.nearest(c)
    dist = float(d[0])
    if dist <= MAX_SCALP_DISTANCE_MM:
        return dist
    for factor, unit in ((1000.0, "metres"), (10.0, "centimetres")):
        _, d_scaled = scalp.nearest(c * factor)
        if float(d_scaled[0]) <= MAX_SCALP_DISTANCE_MM:
            raise TargetRefusedError(
                f"{name}: the coil centre {np.round(c, 4).tolist()} is {dist:.0f} mm from the "
                f"scalp but {float(d_scaled[0]):.1f} mm once multiplied by {factor:g}: the file "
                f"is in {unit}, and millimetres are wanted"
            )
    raise TargetRefusedError(
        f"{name}: the coil centre {np.round(c, 1).tolist()} mm is {dist:.0f} mm from this "
        f"head's scalp (at most {MAX_SCALP_DISTANCE_MM:g}): a target of another subject, or of "
        "another space (MNI, the navigator's own) than this T1's world"
    )


def check_axes_into_head(M: np.ndarray, scalp: ScalpSurface, name: str = "target") -> float:
    """Angle (deg) between the coil's z and the scalp's inward normal under the coil; refuse z
    pointing out of the head (a navigator's coil axes not converted to SimNIBS's).

    Raises
    ------
    TargetRefusedError
        The angle exceeds ``MAX_NORMAL_ANGLE_DEG``.
    """
    A = np.asarray(M, dtype=np.float64)
    i, _ = scalp.nearest(A[:3, 3])
    inward = -scalp.vertex_normals[int(i[0])]
    angle = float(np.degrees(np.arccos(np.clip(A[:3, 2] @ inward, -1.0, 1.0))))
    if angle > MAX_NORMAL_ANGLE_DEG:
        raise TargetRefusedError(
            f"{name}: the coil's z is {angle:.0f} deg from the scalp's inward normal (at most "
            f"{MAX_NORMAL_ANGLE_DEG:g}): z must point into the head (SimNIBS axes); a file in "
            "Localite's (x into the head) or Brainsight's (z out) axes was not converted"
        )
    return angle


def check_clearance(
    M: np.ndarray,
    scalp: ScalpSurface,
    name: str = "target",
    min_clearance_mm: float = MIN_COIL_CLEARANCE_MM,
) -> float:
    """The coil's smallest distance (mm) to the scalp over its face and wing rims; refuse a
    target that leaves less than ``min_clearance_mm`` (the centre's distance alone can hide a
    rim near the scalp on a curved head).

    Raises
    ------
    TargetRefusedError
        The clearance is below ``min_clearance_mm``; the message gives the rim's clearance and
        how much further out the coil would have to go.
    """
    from tmsbot.services.navigator.clearance import coil_clearance_mm, offset_for_clearance

    clearance, _ = coil_clearance_mm(M, scalp)
    if clearance >= min_clearance_mm:
        return clearance
    moved, reached = offset_for_clearance(M, scalp, min_clearance_mm)
    out_mm = float(np.linalg.norm(moved[:3, 3] - np.asarray(M)[:3, 3]))
    raise TargetRefusedError(
        f"{name}: the coil's face comes {clearance:.1f} mm from the scalp (at least "
        f"{min_clearance_mm:g} mm: the head tracker's error could press it on the head); "
        f"move the coil {out_mm:.1f} mm further out along its z (a larger distance from the "
        f"scalp: {reached:.1f} mm clearance then), or tilt it to follow the scalp"
    )


_TEN_TWENTY = re.compile(r"^(fp|af|f|fc|ft|c|cp|t|tp|p|po|o|i)(\d+|z)$")


def side_from_name(name: str) -> str | None:
    """The side of the head a target's name declares: ``"left"``, ``"right"``, ``"midline"``
    or None when it says nothing.

    10-20 labels: odd numbers left (C3), even right (C4), z midline (Cz); words and tags:
    left/right, lh/rh, l_/r_ prefixes, _l/_r suffixes, "lM1"/"rM1"-style prefixes.
    """
    n = str(name).strip().lower()
    m = _TEN_TWENTY.match(n)
    if m:
        num = m.group(2)
        return "midline" if num == "z" else ("left" if int(num) % 2 else "right")
    tokens = re.split(r"[^a-z0-9]+", n)
    if any(t in ("left", "lh", "l", "links", "sinister") for t in tokens):
        return "left"
    if any(t in ("right", "rh", "r", "rechts", "dexter") for t in tokens):
        return "right"
    if re.match(r"^[lr](m1|dlpfc|pmc|ppc|sma|s1|v1|ifg|tpj)$", n):
        return "left" if n[0] == "l" else "right"
    return None


def side_of(M: np.ndarray, scalp: ScalpSurface) -> tuple[str, float]:
    """The side of the head the coil centre is on, and its offset from the midline (mm, RAS x:
    negative is the patient's left)."""
    dx = float(np.asarray(M)[0, 3] - scalp.centre_mm[0])
    if abs(dx) < MIDLINE_MM:
        return "midline", dx
    return ("left" if dx < 0.0 else "right"), dx


def check_side(
    M: np.ndarray, scalp: ScalpSurface, expected: str | None, name: str = "target"
) -> str:
    """The coil's side of the head; refuse it on the other hemisphere than ``expected``.

    Raises
    ------
    TargetRefusedError
        ``expected`` is "left" or "right" and the target is on the other side.
    ValueError
        ``expected`` is not None, "left", "right" or "midline".
    """
    if expected not in (None, "left", "right", "midline"):
        raise ValueError(f"expected side must be left, right, midline or None, got {expected!r}")
    side, dx = side_of(M, scalp)
    if expected in ("left", "right") and side not in (expected, "midline"):
        raise TargetRefusedError(
            f"{name}: declared on the {expected} hemisphere but its coil centre is {abs(dx):.0f} "
            f"mm to the {side} of the head's midline (RAS x {dx:+.0f} mm): a left/right flip "
            "(LPS read as RAS, a radiological image, another subject's target)"
        )
    return side


def check_target(
    M: object,
    scalp: ScalpSurface,
    name: str = "target",
    expected_side: str | None = None,
    min_clearance_mm: float = MIN_COIL_CLEARANCE_MM,
) -> tuple[np.ndarray, dict]:
    """Every check of an imported target; the cleaned pose and what was measured.

    ``expected_side`` None takes it from the name (``side_from_name``).

    Returns
    -------
    matsimnibs : (4, 4) float64
        The pose, re-orthonormalised within rounding.
    report : dict
        ``scalp_distance_mm``, ``normal_angle_deg``, ``coil_clearance_mm``, ``side``,
        ``expected_side``.

    Raises
    ------
    TargetRefusedError
        The first check that fails, with its reason.
    """
    A = check_rigid(M, name)
    dist = check_on_scalp(A, scalp, name)
    angle = check_axes_into_head(A, scalp, name)
    expected = side_from_name(name) if expected_side is None else expected_side
    side = check_side(A, scalp, expected, name)
    clearance = check_clearance(A, scalp, name, min_clearance_mm)
    return A, {
        "scalp_distance_mm": dist,
        "normal_angle_deg": angle,
        "coil_clearance_mm": clearance,
        "side": side,
        "expected_side": expected,
    }
