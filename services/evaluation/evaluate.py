"""The coil's error relative to the phantom head from the two robots' joint logs and the two
calibrations only, with its predicted uncertainty (pure: arrays in, a dict of figures out).

A lab knows where its phantom head is from the phantom robot's joints: ``T_base_head(t) =
T_base_phantombase @ FK_phantom(q_p(t)) @ T_flange_head``, and where its coil is from the coil
robot's: ``T_base_coil(t) = FK_coil(q_c(t)) @ T_flange_coil``. With the target marked on the
phantom (``T_head_target``, the head mesh's frame) the coil's error at t is
``inv(T_base_head(t) @ T_head_target) @ T_base_coil(t)``: its translation (mm) and rotation
angle (deg), the simulator's ``coil_error_mm`` / ``coil_error_deg`` as a real rig can have them.

Figures in the report's terms: RMS, p95 and max; during motion (the head's target point faster
than ``MOTION_MM_S`` or turning faster than ``MOTION_DEG_S``) and at rest; the coil's lag behind
the head by cross-correlation of their velocities. The predicted uncertainty of each RMS comes
from the calibration's covariance (12 parameters: a rotation vector (rad) and a translation (m)
perturbing ``T_base_phantombase`` on the left and ``T_flange_head`` on the right), propagated by
central differences, and from the phantom log's time-stamp uncertainty.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tmsbot import robot as kin
from tmsbot.schemas.geometry import check_transform, invert, pose_error, rotation_from_vector

#: 1-sigma (ms) of the phantom log's stamps against the coil log's, in the predicted
#: uncertainty. The shift of the phantom log that best matched the simulator's truth
#: (2026-12-24, tmsbot.sim's phantom rig): -2.8, 0.0 and +2.5 ms in three runs with turns
#: (RMS 2.2 ms; the turn in orientation +4.0), then -2 and -3 ms in two runs not used to
#: choose it; 2 ms had left a turn's difference outside two sigma.
STAMP_SIGMA_MS = 3.0
#: The head counts as moving above these speeds (its target point, mm/s; its turn, deg/s).
MOTION_MM_S = 2.0
MOTION_DEG_S = 2.0
#: Lags searched by the cross-correlation (ms) and the grid it runs on (ms).
MAX_LAG_MS = 400.0
LAG_GRID_MS = 2.0


@dataclass(frozen=True)
class RobotsCalibration:
    """The two robots and how they stand to each other (``robots.json``).

    Attributes
    ----------
    coil_model, phantom_model : str
    T_flange_coil : (4, 4)
        The coil on the coil robot's flange.
    T_base_phantombase : (4, 4)
        The phantom robot's base in the coil robot's base.
    T_flange_head : (4, 4)
        The phantom head (its mesh frame) on the phantom's flange.
    T_head_target : (4, 4)
        The target marked on the phantom, in the head mesh's frame.
    covariance : (12, 12)
        Of the perturbations (rotation vector rad, translation m) of ``T_base_phantombase``
        (left) then ``T_flange_head`` (right).
    """

    coil_model: str
    phantom_model: str
    T_flange_coil: np.ndarray
    T_base_phantombase: np.ndarray
    T_flange_head: np.ndarray
    T_head_target: np.ndarray
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((12, 12)))

    def __post_init__(self) -> None:
        for name in ("T_flange_coil", "T_base_phantombase", "T_flange_head", "T_head_target"):
            object.__setattr__(self, name, check_transform(getattr(self, name), name))
        C = np.asarray(self.covariance, dtype=np.float64)
        if C.shape != (12, 12) or not np.all(np.isfinite(C)):
            raise ValueError(f"covariance must be a finite (12, 12), got shape {C.shape}")
        object.__setattr__(self, "covariance", C)

    def perturbed(self, delta: np.ndarray) -> RobotsCalibration:
        """The calibration moved by ``delta`` (12,) (the covariance's parameters)."""
        return RobotsCalibration(
            self.coil_model,
            self.phantom_model,
            self.T_flange_coil,
            _exp(delta[:6]) @ self.T_base_phantombase,
            self.T_flange_head @ _exp(delta[6:]),
            self.T_head_target,
            self.covariance,
        )


def _exp(x: np.ndarray) -> np.ndarray:
    """Rigid transform of a (rotation vector rad, translation m) 6-vector."""
    T = np.eye(4)
    T[:3, :3] = rotation_from_vector(np.asarray(x[:3], dtype=np.float64))
    T[:3, 3] = x[3:6]
    return T


def interpolate_joints(t_ns: np.ndarray, stamps_ns: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Joints (m, 6) at ``t_ns`` (m,), linear between the log's samples (``stamps_ns`` (n,)
    increasing, ``q`` (n, 6) rad, continuous)."""
    x = (np.asarray(t_ns, dtype=np.int64) - stamps_ns[0]).astype(np.float64)
    xp = (stamps_ns - stamps_ns[0]).astype(np.float64)
    return np.stack([np.interp(x, xp, q[:, j]) for j in range(6)], axis=1)


def head_poses(q_phantom: np.ndarray, cal: RobotsCalibration) -> np.ndarray:
    """``T_base_head`` (n, 4, 4) of phantom joints (n, 6)."""
    F = kin.forward_batch(q_phantom, cal.phantom_model)
    return cal.T_base_phantombase @ F @ cal.T_flange_head


def coil_poses(q_coil: np.ndarray, cal: RobotsCalibration) -> np.ndarray:
    """``T_base_coil`` (n, 4, 4) of coil-robot joints (n, 6)."""
    return kin.forward_batch(q_coil, cal.coil_model) @ cal.T_flange_coil


def coil_errors(
    T_base_head: np.ndarray, T_base_coil: np.ndarray, T_head_target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Coil-to-target error (mm, deg), each (n,), of head and coil poses (n, 4, 4)."""
    d_m, a_rad = pose_error(T_base_coil, T_base_head @ T_head_target)
    return np.asarray(d_m) * 1e3, np.degrees(np.asarray(a_rad))


def speeds(T: np.ndarray, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear (mm/s) and angular (deg/s) speed (n,) of poses (n, 4, 4) at ``t_ns`` (n,), by
    central differences (one-sided at the ends)."""
    t_s = (t_ns - t_ns[0]) / 1e9
    p = T[:, :3, 3] * 1e3
    v = np.linalg.norm(np.gradient(p, t_s, axis=0), axis=1)
    dR = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])
    angle = np.degrees(np.arccos(np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    w_mid = angle / np.diff(t_s)
    w = np.concatenate([[w_mid[0]], 0.5 * (w_mid[:-1] + w_mid[1:]), [w_mid[-1]]])
    return v, w


def velocity_lag_ms(
    t_ns: np.ndarray,
    p_lead: np.ndarray,
    p_follow: np.ndarray,
    max_lag_ms: float = MAX_LAG_MS,
    min_correlation: float = 0.0,
) -> float | None:
    """How late (ms) ``p_follow`` (n, 3) moves behind ``p_lead`` (n, 3) at ``t_ns`` (n,): the
    lag maximising the cross-correlation of their velocities (resampled on a
    :data:`LAG_GRID_MS` grid; refined by a parabola through the peak). None when the leader
    hardly moves, or the peak's normalised correlation is below ``min_correlation`` (motion
    without features to align, such as a steady drift under the follower's noise)."""
    dt = LAG_GRID_MS * 1e6
    grid = np.arange(t_ns[0], t_ns[-1], dt)
    if grid.size < 10:
        return None
    x = (t_ns - t_ns[0]).astype(np.float64)
    g = (grid - t_ns[0]).astype(np.float64)
    a = np.stack([np.interp(g, x, p_lead[:, i]) for i in range(3)], axis=1)
    b = np.stack([np.interp(g, x, p_follow[:, i]) for i in range(3)], axis=1)
    va, vb = np.diff(a, axis=0), np.diff(b, axis=0)
    va -= va.mean(axis=0)
    vb -= vb.mean(axis=0)
    if np.sum(va * va) < 1e-12:
        return None
    k_max = int(max_lag_ms / LAG_GRID_MS)
    lags = np.arange(-k_max, k_max + 1)
    n = va.shape[0]
    c = np.array(
        [np.sum(va[max(0, -k) : n - max(0, k)] * vb[max(0, k) : n - max(0, -k)]) for k in lags]
    )
    i = int(np.argmax(c))
    norm = np.sqrt(np.sum(va * va) * np.sum(vb * vb))
    if norm <= 0 or c[i] / norm < min_correlation:
        return None
    shift = 0.0
    if 0 < i < len(c) - 1:
        denom = c[i - 1] - 2 * c[i] + c[i + 1]
        if denom < 0:
            shift = 0.5 * (c[i - 1] - c[i + 1]) / denom
    return float((lags[i] + shift) * LAG_GRID_MS)


def error_stats(values: np.ndarray, unit: str) -> dict:
    """n, RMS, p95 and max (the recorder report's fields)."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return {"n": 0, f"rms_{unit}": None, f"p95_{unit}": None, f"max_{unit}": None}
    return {
        "n": int(values.size),
        f"rms_{unit}": round(float(np.sqrt(np.mean(values**2))), 4),
        f"p95_{unit}": round(float(np.percentile(values, 95)), 4),
        f"max_{unit}": round(float(values.max()), 4),
    }


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


@dataclass(frozen=True)
class JointLog:
    """One robot's joint log: stamps (n,) ns increasing, joints (n, 6) rad."""

    stamp_ns: np.ndarray
    q: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.stamp_ns, dtype=np.int64)
        q = np.asarray(self.q, dtype=np.float64)
        if t.ndim != 1 or q.shape != (t.size, 6):
            raise ValueError(
                f"a joint log needs (n,) stamps and (n, 6) joints, got {t.shape}, {q.shape}"
            )
        if t.size < 2 or np.any(np.diff(t) <= 0):
            raise ValueError("a joint log needs at least 2 samples with increasing stamps")
        object.__setattr__(self, "stamp_ns", t)
        object.__setattr__(self, "q", q)


#: The error is evaluated on a uniform grid of this period (ms), as the truth's camera frames
#: sample time uniformly (a log's samples bunch up after a stall).
GRID_MS = 4.0
#: Across a log gap up to this long (ms) joints are interpolated (the gap's effect on the RMS is
#: then part of the predicted uncertainty); longer gaps are left out.
MAX_INTERPOLATE_MS = 1000.0
#: An interval between samples longer than this (ms) is a gap.
GAP_MS = 20.0


def _gap_mask(stamps_ns: np.ndarray, t_ns: np.ndarray, longer_ms: float) -> np.ndarray:
    """Which of ``t_ns`` fall between two log samples more than ``longer_ms`` apart."""
    j = np.clip(np.searchsorted(stamps_ns, t_ns), 1, stamps_ns.size - 1)
    return (stamps_ns[j] - stamps_ns[j - 1]) / 1e6 > longer_ms


def coil_figures(
    phantom: JointLog,
    coil: JointLog,
    cal: RobotsCalibration,
    window_ns: tuple[int, int],
    stamp_sigma_ms: float = STAMP_SIGMA_MS,
    propagate: bool = True,
) -> dict:
    """The coil's error relative to the phantom head over ``window_ns`` (module docstring).

    The error is evaluated every :data:`GRID_MS` inside the window and both logs, joints
    interpolated linearly, across gaps too up to :data:`MAX_INTERPOLATE_MS` (longer ones are
    left out). ``stamp_sigma_ms``: 1-sigma uncertainty of the phantom log's stamps against the
    coil log's (enters the predicted uncertainty, as does the interpolation across gaps).

    Returns
    -------
    dict
        ``n``, ``position``/``orientation`` (:func:`error_stats`), ``moving`` and ``at_rest``
        (the same over each part), ``lag_ms`` (coil behind head), ``predicted_sigma``
        (1-sigma of the RMS figures: ``rms_mm``, ``rms_deg``, from the calibration, the stamps
        and the gaps, each part given), ``interpolated_fraction`` and the series ``series``
        (t_s, mm, deg, moving) for plots.
    """
    lo = max(window_ns[0], phantom.stamp_ns[0], coil.stamp_ns[0])
    hi = min(window_ns[1], phantom.stamp_ns[-1], coil.stamp_ns[-1])
    t = np.arange(lo, hi, GRID_MS * 1e6).astype(np.int64) if hi > lo else np.zeros(0, np.int64)
    if t.size >= 2:
        too_long = _gap_mask(phantom.stamp_ns, t, MAX_INTERPOLATE_MS)
        too_long |= _gap_mask(coil.stamp_ns, t, MAX_INTERPOLATE_MS)
        t = t[~too_long]
    if t.size < 10:
        raise ValueError(
            f"only {t.size} instants inside the tracking window and both logs: nothing to evaluate"
        )
    in_gap = _gap_mask(phantom.stamp_ns, t, GAP_MS) | _gap_mask(coil.stamp_ns, t, GAP_MS)
    qp = interpolate_joints(t, phantom.stamp_ns, phantom.q)
    qc = interpolate_joints(t, coil.stamp_ns, coil.q)

    def evaluate(c: RobotsCalibration, t_shift_ns: float = 0.0):
        q_p = (
            qp
            if t_shift_ns == 0.0
            else interpolate_joints(t + t_shift_ns, phantom.stamp_ns, phantom.q)
        )
        H = head_poses(q_p, c)
        return H, coil_errors(H, coil_poses(qc, c), c.T_head_target)

    H, (e_mm, e_deg) = evaluate(cal)
    target = H @ cal.T_head_target
    v_mm_s, w_deg_s = speeds(target, t)
    moving = (v_mm_s > MOTION_MM_S) | (w_deg_s > MOTION_DEG_S)
    coil_T = coil_poses(qc, cal)
    # No lag where the motion has nothing to align (a steady drift): None, not a number.
    lag = velocity_lag_ms(t, target[:, :3, 3], coil_T[:, :3, 3], min_correlation=0.3)

    def rms_pair(mm: np.ndarray, deg: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return np.array([_rms(mm[mask]), _rms(deg[mask])])

    masks = {"all": np.ones_like(moving), "moving": moving, "at_rest": ~moving}
    base = {k: rms_pair(e_mm, e_deg, m) for k, m in masks.items()}
    # Calibration: central differences along each parameter, 1e-5 (rad or m).
    h = 1e-5
    J = {k: np.zeros((2, 12)) for k in masks}
    for i in range(12 if propagate else 0):
        d = np.zeros(12)
        d[i] = h
        _, (p_mm, p_deg) = evaluate(cal.perturbed(d))
        _, (m_mm, m_deg) = evaluate(cal.perturbed(-d))
        for k, m in masks.items():
            J[k][:, i] = (rms_pair(p_mm, p_deg, m) - rms_pair(m_mm, m_deg, m)) / (2 * h)
    # Stamps: the phantom log shifted by +-1 ms.
    shift = 1e6
    _, (p_mm, p_deg) = evaluate(cal, shift)
    _, (m_mm, m_deg) = evaluate(cal, -shift)
    sigma = {}
    for k, m in masks.items():
        if not m.any():
            sigma[k] = {"rms_mm": None, "rms_deg": None}
            continue
        var_cal = np.einsum("ij,jk,ik->i", J[k], cal.covariance, J[k])
        dt_rate = (rms_pair(p_mm, p_deg, m) - rms_pair(m_mm, m_deg, m)) / 2.0  # per ms
        var_t = (dt_rate * stamp_sigma_ms) ** 2
        # Interpolated across gaps: how much those instants move the figure, as its 1-sigma.
        kept = m & ~in_gap
        var_gap = (
            (base[k] - rms_pair(e_mm, e_deg, kept)) ** 2 if kept.any() and in_gap[m].any() else 0.0
        )
        s = np.sqrt(var_cal + var_t + var_gap)
        sigma[k] = {
            "rms_mm": round(float(s[0]), 4),
            "rms_deg": round(float(s[1]), 4),
            "from_calibration_mm_deg": np.sqrt(var_cal).round(4).tolist(),
            "from_stamps_mm_deg": np.sqrt(var_t).round(4).tolist(),
            "from_gaps_mm_deg": np.sqrt(np.broadcast_to(var_gap, (2,))).round(4).tolist(),
        }
    t0 = int(window_ns[0])
    return {
        "n": int(t.size),
        "position": error_stats(e_mm, "mm"),
        "orientation": error_stats(e_deg, "deg"),
        "moving": {
            "n": int(moving.sum()),
            "position": error_stats(e_mm[moving], "mm"),
            "orientation": error_stats(e_deg[moving], "deg"),
        },
        "at_rest": {
            "n": int((~moving).sum()),
            "position": error_stats(e_mm[~moving], "mm"),
            "orientation": error_stats(e_deg[~moving], "deg"),
        },
        "lag_ms": None if lag is None else round(lag, 1),
        "interpolated_fraction": round(float(in_gap.mean()), 4),
        "predicted_sigma": sigma,
        "rms_check": {k: v.round(4).tolist() for k, v in base.items()},
        "series": {
            "t_s": ((t - t0) / 1e9).round(4).tolist(),
            "error_mm": e_mm.round(4).tolist(),
            "error_deg": e_deg.round(4).tolist(),
            "moving": moving.tolist(),
        },
    }


def head_tracker_figures(
    phantom: JointLog,
    cal: RobotsCalibration,
    T_base_cam: np.ndarray,
    tracker_stamp_ns: np.ndarray,
    T_cam_track: np.ndarray,
    reference_stamp_ns: np.ndarray,
) -> dict:
    """The head tracker's error against the phantom's kinematics (as the report's head error:
    the tracker's head frame tied to the phantom's at the first tracked frame of each head
    reference, and fitted over all of them).

    Parameters
    ----------
    T_base_cam : (4, 4)
        The camera calibration.
    tracker_stamp_ns : (m,), T_cam_track : (m, 4, 4), reference_stamp_ns : (m,)
        TRACKING poses, their stamps and the stamps of their head references.
    """
    from scipy.spatial.transform import Rotation

    t = np.asarray(tracker_stamp_ns, dtype=np.int64)
    inside = (t >= phantom.stamp_ns[0]) & (t <= phantom.stamp_ns[-1])
    t, T_est, refs = (
        t[inside],
        np.asarray(T_cam_track)[inside],
        np.asarray(reference_stamp_ns)[inside],
    )
    if t.size == 0:
        return {"n": 0}
    T_true = invert(check_transform(T_base_cam, "T_base_cam")) @ head_poses(
        interpolate_joints(t, phantom.stamp_ns, phantom.q), cal
    )
    first_mm, first_deg, fit_mm, fit_deg = [], [], [], []
    for ref in np.unique(refs):
        m = refs == ref
        D = invert(T_true[m]) @ T_est[m]
        X0 = D[0]
        Xf = np.eye(4)
        Xf[:3, :3] = Rotation.from_matrix(D[:, :3, :3]).mean().as_matrix()
        Xf[:3, 3] = D[:, :3, 3].mean(axis=0)
        for X, mm, deg in ((X0, first_mm, first_deg), (Xf, fit_mm, fit_deg)):
            d_m, a_rad = pose_error(T_est[m], T_true[m] @ X)
            mm.extend(np.atleast_1d(d_m) * 1e3)
            deg.extend(np.degrees(np.atleast_1d(a_rad)))
    return {
        "n": int(t.size),
        "offset": "fixed at the first tracked frame of each head reference",
        "references": int(np.unique(refs).size),
        "position": error_stats(np.asarray(first_mm), "mm"),
        "orientation": error_stats(np.asarray(first_deg), "deg"),
        "fitted_offset": {
            "position": error_stats(np.asarray(fit_mm), "mm"),
            "orientation": error_stats(np.asarray(fit_deg), "deg"),
        },
    }
