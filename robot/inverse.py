"""Closed-form inverse kinematics of a UR arm: every solution for a flange (or tool) pose.

The inverse follows the closed form of Hawkins (2013), "Analytic inverse kinematics for the
Universal Robots UR-5/UR-10 arms": two shoulder branches (q1), two wrist branches (q5) and two
elbow branches (q3), eight solutions at most. Two deliberate departures, both for conditioning:
q5 is ``atan2(+-|z1 x z6|, z1 . z6)`` from the rotation instead of ``acos`` of a position term,
and q1 is ``phi + atan2(d4, +-sqrt(r^2 - d4^2))`` instead of ``acos(d4 / r)``.

Singular poses get a defined answer, never arbitrary angles:

* wrist (``|sin q5| < WRIST_SINGULAR_TOL``): joints 4 and 6 are parallel and only ``q4 + q6``
  (or ``q4 - q6``) is fixed, so q6 is set to ``q6_ref`` (0 by default;
  :func:`tmsbot.robot.nearest.nearest` passes the current q6) and the others are solved for it;
  both wrist branches coincide.
* shoulder (wrist point in the plane of joints 1 and 2, ``r = d4``): the two q1 branches
  coincide; the square root is clamped at 0 when ``r`` is short of ``d4`` by at most
  ``REACH_TOL_M``.
* elbow (arm straight, ``|cos q3| = 1``): the two q3 branches coincide, clamped likewise.

:func:`inverse` returns a merged branch once; :func:`inverse_batch` keeps all eight slots and
marks validity, so slot ``4 * shoulder + 2 * wrist + elbow`` always means the same branch.
"""

from __future__ import annotations

import math

import numpy as np

from tmsbot.robot.model import WRIST_SINGULAR_TOL, RobotModel, get_model, tool_inverse
from tmsbot.schemas.geometry import check_transform, check_transforms, rigid_rows

_PI = math.pi
_TWO_PI = 2.0 * math.pi

# sqrt(r^2 - d4^2) (m) and sin q3 below which the two shoulder (elbow) branches are taken as one:
# the merged solution is off the goal by ~_BRANCH_MERGE^2 / d4 < 1e-13 m, and the branches it
# replaces differ by ~1e-6 rad at most, so inverse() returns no near-duplicates.
_BRANCH_MERGE = 1e-7


def ik_rows(r: list[float], k: tuple[float, ...], q6_ref: float) -> list[list[float]]:
    """All closed-form solutions for the 12 upper entries of T_base_flange (scalar, wrapped).

    Plain floats and the math module: for one pose this is several times faster than numpy.
    Every angle comes out of atan2 (in [-pi, pi]) or a sum of at most three, so the wrapping
    below is a single conditional step.
    """
    d1, a2, a3, d4, d5, d6, aa, two_a2a3, d4sq, disc_tol, c3_tol = k
    r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = r
    # Wrist point (origin of frame 5): z1 . p5 = d4 fixes q1 (Hawkins eq. for theta1).
    p5x, p5y, p5z = px - d6 * r02, py - d6 * r12, pz - d6 * r22 - d1
    disc = p5x * p5x + p5y * p5y - d4sq
    if disc <= 0.0:
        if disc < -disc_tol:
            return []
        disc = 0.0
    phi = math.atan2(p5y, p5x)
    sq = math.sqrt(disc)
    if sq < _BRANCH_MERGE:
        sq = 0.0
    shoulders = (
        (phi + math.atan2(d4, sq), phi + math.atan2(d4, -sq))
        if sq
        else (phi + math.atan2(d4, 0.0),)
    )
    sols: list[list[float]] = []
    for q1 in shoulders:
        c1, s1 = math.cos(q1), math.sin(q1)
        if q1 > _PI:
            q1 -= _TWO_PI
        elif q1 <= -_PI:
            q1 += _TWO_PI
        # z1 in flange coordinates is (s5 c6, -s5 s6, c5).
        xz = s1 * r00 - c1 * r10
        yz = s1 * r01 - c1 * r11
        c5 = s1 * r02 - c1 * r12
        s5abs = math.sqrt(xz * xz + yz * yz)
        if s5abs < WRIST_SINGULAR_TOL:
            wrists = ((0.0, math.cos(q6_ref), math.sin(q6_ref)),)
        else:
            c6, s6 = xz / s5abs, -yz / s5abs
            wrists = ((s5abs, c6, s6), (-s5abs, -c6, -s6))
        for s5, c6, s6 in wrists:
            q5 = math.atan2(s5, c5)
            q6 = math.atan2(s6, c6)
            if q5 == -_PI:
                q5 = _PI
            if q6 == -_PI:
                q6 = _PI
            # x5 = c6 x6 - s6 y6, y5 = s6 x6 + c6 y6, x4 = c5 x5 - s5 z6, o4 = p5 + d5 y5.
            x4x = c5 * (c6 * r00 - s6 * r01) - s5 * r02
            x4y = c5 * (c6 * r10 - s6 * r11) - s5 * r12
            x4z = c5 * (c6 * r20 - s6 * r21) - s5 * r22
            o4x = p5x + d5 * (s6 * r00 + c6 * r01)
            o4y = p5y + d5 * (s6 * r10 + c6 * r11)
            Y = p5z + d5 * (s6 * r20 + c6 * r21)
            X = c1 * o4x + s1 * o4y
            q234 = math.atan2(x4z, c1 * x4x + s1 * x4y)
            c3 = (X * X + Y * Y - aa) / two_a2a3
            if c3 >= 1.0 or c3 <= -1.0:
                if abs(c3) - 1.0 > c3_tol:
                    continue
                c3 = 1.0 if c3 > 0.0 else -1.0
            s3p = math.sqrt(1.0 - c3 * c3)
            if s3p < _BRANCH_MERGE:
                s3p = 0.0
            phi2 = math.atan2(Y, X)
            for s3 in (s3p, -s3p) if s3p else (0.0,):
                q3 = math.atan2(s3, c3)
                q2 = phi2 - math.atan2(a3 * s3, a2 + a3 * c3)
                if q2 > _PI:
                    q2 -= _TWO_PI
                elif q2 <= -_PI:
                    q2 += _TWO_PI
                q4 = q234 - q2 - q3
                if q4 > _PI:
                    q4 -= _TWO_PI
                elif q4 <= -_PI:
                    q4 += _TWO_PI
                sols.append([q1, q2, q3, q4, q5, q6])
    return sols


def flange_rows(T: object, Tinv_tool: np.ndarray | None, name: str) -> list[float]:
    if Tinv_tool is None:
        return rigid_rows(T, name)
    return (check_transform(T, name) @ Tinv_tool).ravel().tolist()[:12]


def inverse(
    T_base_flange: object,
    model: str | RobotModel = "ur5",
    T_flange_tool: object | None = None,
    q6_ref: float = 0.0,
) -> np.ndarray:
    """Every closed-form inverse-kinematics solution for a flange (or tool) pose.

    Parameters
    ----------
    T_base_flange : (4, 4) array_like
        Goal pose of the flange in the DH base (m); the tool pose ``T_base_tool`` when
        ``T_flange_tool`` is given (then ``T_base_flange = T_base_tool @ inv(T_flange_tool)``).
    model : str or RobotModel
    T_flange_tool : (4, 4) array_like, optional
        Tool pose in the flange frame (m).
    q6_ref : float
        q6 (rad) to use at a wrist singularity, where only q4 +- q6 is determined.

    Returns
    -------
    (k, 6) ndarray
        Distinct solutions (rad, each wrapped into (-pi, pi]), ``k <= 8``; (0, 6) when the pose is
        out of reach. Each maps back through :func:`forward` to the goal within ~1e-12.

    Raises
    ------
    ValueError
        Unknown model; a transform not (4, 4), not finite, or not rigid (see
        :func:`check_transform`).
    """
    k = get_model(model)._k
    r = flange_rows(T_base_flange, tool_inverse(T_flange_tool), "T_base_flange")
    sols = ik_rows(r, k, float(q6_ref))
    return np.array(sols, dtype=np.float64).reshape(len(sols), 6)


def inverse_batch(
    T_base_flange: object,
    model: str | RobotModel = "ur5",
    T_flange_tool: object | None = None,
    q6_ref: object = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`inverse`: all eight branch slots for many poses.

    Parameters
    ----------
    T_base_flange : (n, 4, 4) array_like
        Goal flange poses in the DH base (m), or tool poses when ``T_flange_tool`` is given.
    model : str or RobotModel
    T_flange_tool : (4, 4) array_like, optional
        Tool pose in the flange frame (m), the same for every goal.
    q6_ref : float or (n,) array_like
        q6 (rad) used at a wrist singularity.

    Returns
    -------
    Q : (n, 8, 6) ndarray
        Solutions (rad, wrapped into (-pi, pi]); slot ``4 * shoulder + 2 * wrist + elbow``. NaN
        where invalid. At a singularity two slots hold the same solution.
    valid : (n, 8) ndarray of bool
        Which slots hold a solution.

    Raises
    ------
    ValueError
        Unknown model, or a transform not (n, 4, 4) / not finite / not rigid (the message names
        the first bad index).
    """
    k = get_model(model)._k
    T = check_transforms(T_base_flange, "T_base_flange")
    return ik_batch(T, k, tool_inverse(T_flange_tool), q6_ref)


def wrap_inplace(x: np.ndarray) -> np.ndarray:
    """Wrap into (-pi, pi] in place: x - 2 pi ceil((x - pi) / 2 pi), no large temporaries."""
    t = x - _PI
    t *= 1.0 / _TWO_PI
    np.ceil(t, out=t)
    t *= -_TWO_PI
    x += t
    x[x <= -_PI] += _TWO_PI  # only rounding at the boundary lands here
    return x


def ik_batch(
    T: np.ndarray, k: tuple[float, ...], Tinv_tool: np.ndarray | None, q6_ref: object
) -> tuple[np.ndarray, np.ndarray]:
    """The same algebra as :func:`ik_rows` on arrays: axis order (shoulder, wrist, elbow, n)."""
    d1, a2, a3, d4, d5, d6, aa, two_a2a3, d4sq, disc_tol, c3_tol = k
    if Tinv_tool is not None:
        T = T @ Tinv_tool
    n = T.shape[0]
    r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = T.reshape(n, 16)[:, :12].T.copy()
    p5x, p5y, p5z = px - d6 * r02, py - d6 * r12, pz - d6 * r22 - d1
    disc = p5x * p5x + p5y * p5y - d4sq
    ok1 = disc >= -disc_tol
    sq = np.sqrt(np.maximum(disc, 0.0))
    sq[sq < _BRANCH_MERGE] = 0.0
    phi = np.arctan2(p5y, p5x)
    a = np.arctan2(d4, sq)
    q1 = np.empty((2, n))
    q1[0] = phi + a
    q1[1] = phi - a + math.copysign(_PI, d4)  # atan2(d4, -sq) = sign(d4) pi - atan2(d4, sq)
    c1, s1 = np.cos(q1), np.sin(q1)

    # Wrist, "+" branch (s5 >= 0) as (2, n); the "-" branch is (-q5, q6 + pi, q234 + pi, -y5).
    xz = s1 * r00 - c1 * r10
    yz = s1 * r01 - c1 * r11
    c5 = s1 * r02 - c1 * r12
    s5 = np.sqrt(xz * xz + yz * yz)
    sing = s5 < WRIST_SINGULAR_TOL
    any_sing = bool(sing.any())
    if any_sing:
        s5[sing] = 1.0
    c6 = xz / s5
    s6 = yz / s5
    np.negative(s6, out=s6)
    if any_sing:
        ref = np.broadcast_to(np.asarray(q6_ref, dtype=np.float64), (n,))
        ref = np.broadcast_to(ref, (2, n))[sing]
        s5[sing] = 0.0
        c6[sing] = np.cos(ref)
        s6[sing] = np.sin(ref)
    q5 = np.arctan2(s5, c5)
    q6 = np.arctan2(s6, c6)
    x4x = c5 * (c6 * r00 - s6 * r01) - s5 * r02
    x4y = c5 * (c6 * r10 - s6 * r11) - s5 * r12
    x4z = c5 * (c6 * r20 - s6 * r21) - s5 * r22
    q234 = np.arctan2(x4z, c1 * x4x + s1 * x4y)
    X0 = c1 * p5x + s1 * p5y
    Xd = d5 * (c1 * (s6 * r00 + c6 * r01) + s1 * (s6 * r10 + c6 * r11))
    Yd = d5 * (s6 * r20 + c6 * r21)
    X = np.empty((2, 2, n))
    Y = np.empty((2, 2, n))
    np.add(X0, Xd, out=X[:, 0])
    np.subtract(X0, Xd, out=X[:, 1])
    np.add(p5z, Yd, out=Y[:, 0])
    np.subtract(p5z, Yd, out=Y[:, 1])

    # Elbow, from the planar two-link problem in frame 1 (2, 2, n).
    c3 = X * X
    c3 += Y * Y
    c3 -= aa
    c3 *= 1.0 / two_a2a3
    ok3 = np.abs(c3) <= 1.0 + c3_tol
    np.clip(c3, -1.0, 1.0, out=c3)
    s3 = c3 * c3
    np.subtract(1.0, s3, out=s3)
    np.sqrt(s3, out=s3)
    s3[s3 < _BRANCH_MERGE] = 0.0
    q3 = np.arctan2(s3, c3)
    phi2 = np.arctan2(Y, X)
    s3 *= a3
    c3 *= a3
    c3 += a2
    beta = np.arctan2(s3, c3)  # atan2(a3 s3, a2 + a3 c3); the "-" elbow negates it

    out = np.empty((6, 2, 2, 2, n))
    out[0] = q1[:, None, None, :]
    np.subtract(phi2, beta, out=out[1, :, :, 0])
    np.add(phi2, beta, out=out[1, :, :, 1])
    out[2, :, :, 0] = q3
    np.negative(q3, out=out[2, :, :, 1])
    out[3, :, 0] = q234[:, None, :]
    out[3, :, 1] = (q234 + _PI)[:, None, :]
    out[3] -= out[1]
    out[3] -= out[2]
    out[4, :, 0] = q5[:, None, :]
    out[4, :, 1] = -q5[:, None, :]
    out[5, :, 0] = q6[:, None, :]
    out[5, :, 1] = (q6 + _PI)[:, None, :]
    valid = np.broadcast_to(ok1 & ok3[:, :, None, :], (2, 2, 2, n)).copy()
    if any_sing:
        # At a wrist singularity both wrist slots hold the q6 = q6_ref solution.
        for i in range(2):
            cols = sing[i]
            out[:, i, 1, :, cols] = out[:, i, 0, :, cols]
            valid[i, 1, :, cols] = valid[i, 0, :, cols]
    wrap_inplace(out)
    out = out.reshape(6, 8, n)
    valid = valid.reshape(8, n)
    out[:, ~valid] = np.nan
    return np.ascontiguousarray(out.transpose(2, 1, 0)), np.ascontiguousarray(valid.T)
