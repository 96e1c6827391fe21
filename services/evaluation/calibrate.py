"""Robot-to-robot calibration from touches: ``T_base_phantombase`` and the phantom's
``T_flange_head`` (pure: a touch session in, the calibration and its covariance out).

What a lab can do: mark points on the phantom head (known in the head mesh's frame), move the
phantom to several poses and at each touch marked points with a pointer on the coil robot's
flange (``T_flange_tip``), logging both robots' joints. At phantom pose i, touch k of point
``p_k``::

    FK_coil(q_ik) @ tip = T_base_phantombase @ FK_phantom(q_i) @ T_flange_head @ p_k

Solved in two steps: a linear start (each pose's head pose by a rigid fit of its touched
points, then ``A_i @ inv(Y) = X @ F_i`` linear in the 24 entries of the two rotations and
translations, as QR24 (Ernst et al. 2012) does for hand-eye, rotations orthonormalised), then
Gauss-Newton on every touch's point residual (scipy's least_squares) over 12 parameters: a
rotation vector (rad) and a translation (m) moving ``T_base_phantombase`` on the left and
``T_flange_head`` on the right. Their covariance is ``s^2 inv(J^T J)`` with ``s^2`` the
residuals' variance (the covariance ``tmsbot evaluate`` propagates).

A pose set that cannot determine the answer is refused with the reason: too few poses or
touches, collinear points, every pose turned about one axis (the mount's offset along that axis
and the base's cannot be told apart), or an ill-conditioned problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot import robot as kin
from tmsbot.schemas.geometry import check_transform, invert, project_to_so3, rotation_vector
from tmsbot.services.evaluation.evaluate import RobotsCalibration, _exp

FORMAT = "tmsbot-touches/1"
MIN_POSES = 3
MIN_POINTS_PER_POSE = 3
#: Relative phantom rotations smaller than this (deg) do not count as turns.
MIN_TURN_DEG = 3.0
#: Every turn's axis within this (deg) of one line: all about one axis.
ONE_AXIS_DEG = 10.0
#: Largest condition number of J^T J accepted.
MAX_CONDITION = 1e12


class DegeneratePosesError(ValueError):
    """The touches cannot determine the calibration (the message says why)."""


@dataclass(frozen=True)
class TouchSolution:
    """The calibration, the residuals (mm) of every touch and the 1-sigma of the result."""

    calibration: RobotsCalibration
    residuals_mm: np.ndarray
    n_poses: int
    n_touches: int
    sigma_base_deg_mm: tuple[float, float]
    sigma_mount_deg_mm: tuple[float, float]

    def summary(self) -> dict:
        r = self.residuals_mm
        return {
            "poses": self.n_poses,
            "touches": self.n_touches,
            "residual_rms_mm": round(float(np.sqrt(np.mean(r**2))), 4),
            "residual_max_mm": round(float(r.max()), 4),
            "sigma_T_base_phantombase_deg_mm": [round(x, 4) for x in self.sigma_base_deg_mm],
            "sigma_T_flange_head_deg_mm": [round(x, 4) for x in self.sigma_mount_deg_mm],
        }


def _kabsch(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Rigid T (4, 4) with ``Q ~ T @ P`` for point sets (n, 3)."""
    cp, cq = P.mean(axis=0), Q.mean(axis=0)
    U, _, Vt = np.linalg.svd((P - cp).T @ (Q - cq))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, cq - R @ cp
    return T


def _check_axes(F: list[np.ndarray]) -> None:
    """Refuse poses whose relative turns are all about one axis (or none at all)."""
    axes = []
    for i in range(len(F)):
        for j in range(i + 1, len(F)):
            w = rotation_vector((invert(F[i]) @ F[j])[:3, :3])
            if np.degrees(np.linalg.norm(w)) >= MIN_TURN_DEG:
                axes.append(w / np.linalg.norm(w))
    if not axes:
        raise DegeneratePosesError(
            f"the phantom poses differ by less than {MIN_TURN_DEG:g} deg of rotation: "
            "turn the phantom between poses"
        )
    A = np.asarray(axes)
    # The spread of the axes (sign-free): the second singular value of the stack.
    s = np.linalg.svd(A, compute_uv=False)
    spread_deg = np.degrees(np.arcsin(min(1.0, s[1] / s[0]))) if len(s) > 1 else 0.0
    if spread_deg < ONE_AXIS_DEG:
        main = A[0] if A[0] @ np.array([0, 0, 1.0]) >= 0 else -A[0]
        raise DegeneratePosesError(
            "every phantom pose is turned about one axis (flange frame "
            f"[{main[0]:.2f}, {main[1]:.2f}, {main[2]:.2f}], spread {spread_deg:.1f} deg < "
            f"{ONE_AXIS_DEG:g} deg): the head's offset along it cannot be told from the base's; "
            "add poses turned about another axis"
        )


def parse_session(session: dict) -> dict:
    """Validate a touch session (module docstring; ``sim/phantom_touch.py`` writes one)."""
    if session.get("format") != FORMAT:
        raise ValueError(f"touch session format must be {FORMAT!r}, got {session.get('format')!r}")
    try:
        points = {k: np.asarray(v, dtype=np.float64) for k, v in session["points_head_m"].items()}
        poses = session["poses"]
        out = {
            "coil_model": session["coil_model"],
            "phantom_model": session["phantom_model"],
            "T_flange_tip": check_transform(np.asarray(session["T_flange_tip"]), "T_flange_tip"),
            "T_flange_coil": check_transform(np.asarray(session["T_flange_coil"]), "T_flange_coil"),
            "T_head_target": check_transform(np.asarray(session["T_head_target"]), "T_head_target"),
            "points": points,
            "poses": [
                (
                    np.asarray(p["q_phantom"], dtype=np.float64),
                    [(t["point"], np.asarray(t["q_coil"], dtype=np.float64)) for t in p["touches"]],
                )
                for p in poses
            ],
        }
    except KeyError as error:
        raise ValueError(f"touch session lacks {error}") from None
    for name, p in points.items():
        if p.shape != (3,):
            raise ValueError(f"point {name!r} must be (3,) m, got {p.shape}")
    for i, (_, touches) in enumerate(out["poses"]):
        for name, _ in touches:
            if name not in points:
                raise ValueError(f"pose {i} touches unknown point {name!r}")
    return out


def solve_touches(session: dict) -> TouchSolution:
    """The calibration from a touch session (module docstring).

    Raises
    ------
    DegeneratePosesError
        When the poses or touches cannot determine it (the reason named).
    ValueError
        For a malformed session.
    """
    from scipy.optimize import least_squares

    s = parse_session(session)
    poses = s["poses"]
    if len(poses) < MIN_POSES:
        raise DegeneratePosesError(f"{len(poses)} phantom pose(s): at least {MIN_POSES} are needed")
    F, heads, rows = [], [], []  # rows: (pose index, point in head (3,), tip in base (3,))
    for i, (q_p, touches) in enumerate(poses):
        names = {n for n, _ in touches}
        if len(names) < MIN_POINTS_PER_POSE:
            raise DegeneratePosesError(
                f"pose {i}: {len(names)} distinct point(s) touched, at least "
                f"{MIN_POINTS_PER_POSE} (not on one line) are needed"
            )
        P = np.array([s["points"][n] for n, _ in touches])
        Q = np.array(
            [kin.forward(q, s["coil_model"], s["T_flange_tip"])[:3, 3] for _, q in touches]
        )
        sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
        if sv[1] < 1e-3 * max(sv[0], 1e-12) or sv[1] < 5e-3:
            raise DegeneratePosesError(f"pose {i}: the touched points lie on one line")
        F.append(kin.forward(q_p, s["phantom_model"]))
        heads.append(_kabsch(P, Q))
        rows += [(i, p, q) for p, q in zip(P, Q, strict=True)]
    _check_axes(F)

    # Linear start: A_i @ Z = X @ F_i with Z = inv(Y) (QR24's form). The rotations first, as
    # the null vector of R_A R_Z = R_X R_F (18 unknowns): solved with the translations at once
    # (QR24's 24) the scale of the rotations is free whenever the phantom turns about one
    # point, as a head on a robot does.
    eye = np.eye(3)
    eqs = [
        np.hstack([-np.kron(Fi[:3, :3].T, eye), np.kron(eye, A[:3, :3])])
        for A, Fi in zip(heads, F, strict=True)
    ]
    v = np.linalg.svd(np.vstack(eqs))[2][-1]
    RX, RZ = v[0:9].reshape(3, 3, order="F"), v[9:18].reshape(3, 3, order="F")
    scale = np.cbrt(np.linalg.det(RX))
    RX, RZ = project_to_so3(RX / scale), project_to_so3(RZ / scale)
    # Translations again with the rotations fixed.
    M, b = [], []
    for A, Fi in zip(heads, F, strict=True):
        M.append(np.hstack([-eye, A[:3, :3]]))
        b.append(RX @ Fi[:3, 3] - A[:3, 3])
    t = np.linalg.lstsq(np.vstack(M), np.concatenate(b), rcond=None)[0]
    X0, Z0 = np.eye(4), np.eye(4)
    X0[:3, :3], X0[:3, 3] = RX, t[:3]
    Z0[:3, :3], Z0[:3, 3] = RZ, t[3:]
    Y0 = invert(Z0)

    idx = np.array([r[0] for r in rows])
    P_head = np.array([r[1] for r in rows])
    Q_base = np.array([r[2] for r in rows])
    F_all = np.asarray(F)[idx]

    def predicted(x: np.ndarray) -> np.ndarray:
        X = _exp(x[:6]) @ X0
        Y = Y0 @ _exp(x[6:])
        T = X @ F_all @ Y
        return np.einsum("nij,nj->ni", T[:, :3, :3], P_head) + T[:, :3, 3]

    def residual(x: np.ndarray) -> np.ndarray:
        return (predicted(x) - Q_base).ravel()

    fit = least_squares(residual, np.zeros(12), method="lm", xtol=1e-15, ftol=1e-15)
    J = fit.jac
    JtJ = J.T @ J
    cond = np.linalg.cond(JtJ)
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        raise DegeneratePosesError(
            f"the touches leave the calibration undetermined (condition number {cond:.1e} > "
            f"{MAX_CONDITION:.0e}): add poses turned about other axes and points farther apart"
        )
    dof = residual(fit.x).size - 12
    if dof <= 0:
        raise DegeneratePosesError(f"{len(rows)} touches: more than 4 are needed for 12 unknowns")
    s2 = float(np.sum(fit.fun**2) / dof)
    # The covariance in robots.json's parameters: the solution itself is the new origin, so
    # re-linearise there (the solved perturbation is folded into X and Y).
    X = _exp(fit.x[:6]) @ X0
    Y = Y0 @ _exp(fit.x[6:])
    X0, Y0 = X, Y
    J0 = _numeric_jacobian(residual, np.zeros(12))
    cov = s2 * np.linalg.inv(J0.T @ J0)
    res_mm = np.linalg.norm(fit.fun.reshape(-1, 3), axis=1) * 1e3
    sd = np.sqrt(np.diag(cov))
    # The base's origin moves by w x t_X + v under a left perturbation (w, v): its position's
    # 1-sigma carries the rotation's lever arm (the base stands ~1 m from the head).
    G = np.hstack([-_skew(X[:3, 3]), np.eye(3)])
    sd_base_origin = np.sqrt(np.diag(G @ cov[:6, :6] @ G.T))
    cal = RobotsCalibration(
        coil_model=s["coil_model"],
        phantom_model=s["phantom_model"],
        T_flange_coil=s["T_flange_coil"],
        T_base_phantombase=X,
        T_flange_head=Y,
        T_head_target=s["T_head_target"],
        covariance=cov,
    )
    return TouchSolution(
        cal,
        res_mm,
        len(poses),
        len(rows),
        (float(np.degrees(np.linalg.norm(sd[0:3]))), float(1e3 * np.linalg.norm(sd_base_origin))),
        (float(np.degrees(np.linalg.norm(sd[6:9]))), float(1e3 * np.linalg.norm(sd[9:12]))),
    )


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


def _numeric_jacobian(f, x: np.ndarray, h: float = 1e-7) -> np.ndarray:
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = h
        cols.append((f(x + d) - f(x - d)) / (2 * h))
    return np.stack(cols, axis=1)
