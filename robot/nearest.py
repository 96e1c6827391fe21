"""The inverse-kinematics solution nearest the current joints, inside the joint limits.

Frames and units as in :mod:`tmsbot.robot.model`; the solutions come from
:mod:`tmsbot.robot.inverse`.
"""

from __future__ import annotations

import math

import numpy as np

from tmsbot.robot.inverse import flange_rows, ik_batch, ik_rows, wrap_inplace
from tmsbot.robot.model import RobotModel, check_Q, check_q, get_model, tool_inverse
from tmsbot.schemas.geometry import check_transforms

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def _limits_rows(joint_limits: object | None, m: RobotModel) -> list[list[float]]:
    if joint_limits is None:
        return m.joint_limits_rad.tolist()
    L = np.asarray(joint_limits, dtype=np.float64)
    if L.shape != (6, 2):
        raise ValueError(f"joint_limits must be (6, 2), got {L.shape}")
    rows = L.tolist()
    # On floats (NaN is the one value unequal to itself): numpy's checks cost more per solve.
    if any(lo != lo or hi != hi or lo > hi for lo, hi in rows):
        raise ValueError("joint_limits must be [lower, upper] rows with lower <= upper, no NaN")
    return rows


def _weights_list(weights: object | None) -> list[float] | None:
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (6,):
        raise ValueError(f"weights must be (6,), got {w.shape}")
    out = w.tolist()
    if not all(math.isfinite(x) and x >= 0.0 for x in out):
        raise ValueError(f"weights must be finite and >= 0, got {out}")
    return out


def nearest(
    T_base_flange: object,
    q_current: object,
    model: str | RobotModel = "ur5",
    weights: object | None = None,
    joint_limits: object | None = None,
    T_flange_tool: object | None = None,
) -> np.ndarray | None:
    """The inverse-kinematics solution closest to the current joint angles.

    The seed's rule: every solution angle is moved by a whole number of turns to the value
    nearest the current angle (for ``|q_current| <= 2 pi`` this is the choice among 0, +2 pi and
    -2 pi); if that value is outside the joint limits it is moved by whole turns towards the
    range, and the solution is dropped if no such value is inside. Of the rest, the one with the
    least ``sum(weights * |q - q_current|)`` wins (ties: lowest branch slot). At a wrist
    singularity q6 is kept at the current q6.

    Parameters
    ----------
    T_base_flange : (4, 4) array_like
        Goal flange pose in the DH base (m), or tool pose when ``T_flange_tool`` is given.
    q_current : (6,) array_like of float
        Current joint angles (rad), not wrapped.
    model : str or RobotModel
    weights : (6,) array_like of float, optional
        Non-negative per-joint weights of the distance; all ones by default.
    joint_limits : (6, 2) array_like of float, optional
        [lower, upper] per joint (rad); the model's limits (+-2 pi for UR arms) by default. Use
        ``[-inf, inf]`` rows for none.
    T_flange_tool : (4, 4) array_like, optional
        Tool pose in the flange frame (m).

    Returns
    -------
    (6,) ndarray or None
        Joint angles (rad, continuous with ``q_current``, not wrapped), or None when the pose is
        out of reach or every solution violates the limits.

    Raises
    ------
    ValueError
        Bad model, transform, ``q_current``, ``weights`` or ``joint_limits``.
    """
    return solve_nearest(T_base_flange, q_current, model, weights, joint_limits, T_flange_tool)[0]


def solve_nearest(
    T_base_flange: object,
    q_current: object,
    model: str | RobotModel = "ur5",
    weights: object | None = None,
    joint_limits: object | None = None,
    T_flange_tool: object | None = None,
) -> tuple[np.ndarray | None, int]:
    """:func:`nearest`, and how many closed-form solutions the pose has, from one solve.

    Returns
    -------
    (q, n_solutions)
        ``q`` as :func:`nearest` returns it (None: out of reach or every solution outside the
        limits); ``n_solutions`` as ``len(inverse(...))``, 0 when the pose is out of reach.
        The ik-solver answers "unreachable" and "limits" apart without solving twice.

    Raises
    ------
    ValueError
        As :func:`nearest`.
    """
    m = get_model(model)
    cur = check_q(q_current, "q_current")
    r = flange_rows(T_base_flange, tool_inverse(T_flange_tool), "T_base_flange")
    w = _weights_list(weights)
    lim = _limits_rows(joint_limits, m)
    best: list[float] | None = None
    best_cost = math.inf
    solutions = ik_rows(r, m._k, cur[5])
    joints = tuple(zip(cur, lim, w if w is not None else (1.0,) * 6, strict=True))
    for s in solutions:
        cost = 0.0
        cand = []
        for sj, (c, (lo, hi), wj) in zip(s, joints, strict=True):
            v = sj - c
            # The wrap below (as wrap_angle) adds no turn for |v| < 3 < pi: skip its ceil.
            v = c + v if -3.0 < v < 3.0 else c + v - _TWO_PI * math.ceil((v - _PI) / _TWO_PI)
            if v > hi:
                v -= _TWO_PI * math.ceil((v - hi) / _TWO_PI)
                if v < lo:
                    break
            elif v < lo:
                v += _TWO_PI * math.ceil((lo - v) / _TWO_PI)
                if v > hi:
                    break
            cost += wj * abs(v - c)
            if cost >= best_cost:
                break  # the weights are >= 0: this one can no longer be the least
            cand.append(v)
        else:
            best_cost, best = cost, cand
    return (None if best is None else np.array(best)), len(solutions)


def nearest_batch(
    T_base_flange: object,
    q_current: object,
    model: str | RobotModel = "ur5",
    weights: object | None = None,
    joint_limits: object | None = None,
    T_flange_tool: object | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`nearest` for many goals.

    Parameters
    ----------
    T_base_flange : (n, 4, 4) array_like
        Goal poses (m).
    q_current : (6,) or (n, 6) array_like of float
        Current joint angles (rad), one for all goals or one per goal.
    model, weights, joint_limits, T_flange_tool
        As in :func:`nearest`.

    Returns
    -------
    q : (n, 6) ndarray
        Chosen joint angles (rad); NaN rows where nothing was found.
    found : (n,) ndarray of bool
    """
    m = get_model(model)
    T = check_transforms(T_base_flange, "T_base_flange")
    n = T.shape[0]
    cur = np.asarray(q_current, dtype=np.float64)
    if cur.shape == (6,):
        cur = np.broadcast_to(cur, (n, 6))
    cur = check_Q(cur, "q_current")
    if cur.shape[0] != n:
        raise ValueError(f"q_current must be (6,) or ({n}, 6), got {cur.shape}")
    w = _weights_list(weights)
    lim = np.asarray(_limits_rows(joint_limits, m))
    Q, valid = ik_batch(T, m._k, tool_inverse(T_flange_tool), cur[:, 5])
    c = cur[:, None, :]
    V = wrap_inplace(Q - c)
    V += c
    lo, hi = lim[:, 0], lim[:, 1]
    over = hi < V
    if over.any():
        V = np.where(over, V - _TWO_PI * np.ceil((V - hi) / _TWO_PI), V)
    under = lo > V
    if under.any():
        V = np.where(under, V + _TWO_PI * np.ceil((lo - V) / _TWO_PI), V)
    inside = np.all((lo <= V) & (hi >= V), axis=2)
    ok = valid & inside
    D = np.abs(V - c)
    cost = D.sum(axis=2) if w is None else D @ np.asarray(w)
    cost = np.where(ok, cost, np.inf)
    i = np.argmin(cost, axis=1)
    found = ok[np.arange(n), i]
    q = np.where(found[:, None], V[np.arange(n), i], np.nan)
    return q, found
