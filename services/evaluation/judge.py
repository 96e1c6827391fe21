"""A recording judged against the phantom: the input checks first, then the figures
(``tmsbot evaluate``'s JSON); nothing is evaluated when a check is fatal."""

from __future__ import annotations

import numpy as np

from tmsbot.services.evaluation import checks
from tmsbot.services.evaluation.evaluate import (
    STAMP_SIGMA_MS,
    JointLog,
    RobotsCalibration,
    coil_figures,
    head_poses,
    head_tracker_figures,
    interpolate_joints,
    velocity_lag_ms,
)
from tmsbot.services.evaluation.recording import RecordedLogs, arrays

#: The tracker's and the phantom's turning must correlate at least this well (normalised) for
#: their lag to say anything about the clocks; less (a slow drift, breathing under the
#: tracker's noise) leaves the clocks to the receipt check.
MIN_CORRELATION = 0.5


def cumulative_turn_deg(T: np.ndarray) -> np.ndarray:
    """The angle (deg) a sequence of poses (n, 4, 4) has turned through, summed step by step:
    the same in every frame (a fixed frame change leaves each step's angle as it was)."""
    dR = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])
    step = np.degrees(np.arccos(np.clip((np.trace(dR, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return np.concatenate([[0.0], np.cumsum(step)])


def tracker_lag_ms(a: dict, cal: RobotsCalibration, window_ns: tuple[int, int]) -> float | None:
    """How late (ms) the head tracker's turning is behind the phantom's, by the stamps."""
    t = a["tracker_t"]
    inside = (t >= max(window_ns[0], a["phantom_t"][0])) & (
        t <= min(window_ns[1], a["phantom_t"][-1])
    )
    if inside.sum() < 30:
        return None
    t, T_track = t[inside], a["tracker_T"][inside]
    H = head_poses(interpolate_joints(t, a["phantom_t"], a["phantom_q"]), cal)

    def as_path(T: np.ndarray) -> np.ndarray:
        p = np.zeros((T.shape[0], 3))
        p[:, 0] = cumulative_turn_deg(T)
        return p

    if cumulative_turn_deg(H)[-1] < 5.0:
        return None
    return velocity_lag_ms(
        t, as_path(H), as_path(T_track), max_lag_ms=1000.0, min_correlation=MIN_CORRELATION
    )


def judge(
    logs: RecordedLogs,
    cal: RobotsCalibration,
    T_base_cam: np.ndarray | None = None,
    stamp_sigma_ms: float = STAMP_SIGMA_MS,
) -> dict:
    """The evaluation of one recording (the CLI writes it as JSON)."""
    a = arrays(logs)
    window = logs.window_ns
    findings: list[checks.Finding] = []
    if window is None:
        findings.append(checks.Finding("no_tracking", True, "no track goal: nothing tracked"))
    if a["phantom_t"].size < 2:
        findings.append(checks.Finding("no_phantom_log", True, "no phantom/joint_state"))
    if a["coil_t"].size < 2:
        findings.append(checks.Finding("no_coil_log", True, "no robot_driver/joint_state"))
    out: dict = {"window_s": None, "clock": {}}
    if not any(f.fatal for f in findings):
        out["window_s"] = round((window[1] - window[0]) / 1e9, 3)
        findings += checks.model_findings(logs.phantom_models, cal.phantom_model, "phantom robot")
        findings += checks.model_findings(logs.coil_models, cal.coil_model, "coil robot")
        receipt, median = checks.receipt_findings(a["phantom_t"], a["phantom_log"])
        findings += receipt
        lag = tracker_lag_ms(a, cal, window)
        findings += checks.motion_findings(lag)
        out["clock"] = {
            "receive_delay_ms_median": round(median, 2),
            "tracker_behind_phantom_ms": None if lag is None else round(lag, 1),
        }
        findings += checks.gap_findings(a["phantom_t"], window)
    out["findings"] = [f.as_dict() for f in findings]
    out["evaluated"] = not any(f.fatal for f in findings)
    if not out["evaluated"]:
        out["refused"] = "; ".join(f.detail for f in findings if f.fatal)
        return out
    phantom = JointLog(a["phantom_t"], a["phantom_q"])
    coil = JointLog(a["coil_t"], a["coil_q"])
    out["coil_error"] = coil_figures(phantom, coil, cal, window, stamp_sigma_ms=stamp_sigma_ms)
    if T_base_cam is not None and a["tracker_t"].size:
        lo, hi = window
        m = (a["tracker_t"] >= lo) & (a["tracker_t"] <= hi)
        out["head_error"] = head_tracker_figures(
            phantom, cal, T_base_cam, a["tracker_t"][m], a["tracker_T"][m], a["tracker_ref"][m]
        )
    return out
