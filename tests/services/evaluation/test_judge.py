"""A recording's logs judged (services/evaluation/judge.py): checked first, then evaluated;
nothing is evaluated on mismatched clocks."""

from __future__ import annotations

import numpy as np
import pytest
from phantom_scenario import calibration, session
from scipy.spatial.transform import Rotation

from tmsbot.schemas.geometry import invert, make_transform
from tmsbot.services.evaluation.evaluate import head_poses
from tmsbot.services.evaluation.judge import judge
from tmsbot.services.evaluation.recording import RecordedLogs

T_BASE_CAM = make_transform(Rotation.from_rotvec([2.0, 0.3, -0.4]).as_matrix(), [0.2, 1.0, 0.7])


@pytest.fixture(scope="module")
def logs_of():
    phantom, coil, window = session(lag_s=0.03, offset_mm=0.4, duration_s=16.0)
    cal = calibration()

    def make(shift_ms: float = 0.0, model: str = "ur5", hole_s=None) -> RecordedLogs:
        keep = np.ones(phantom.stamp_ns.size, bool)
        if hole_s is not None:
            t_s = (phantom.stamp_ns - phantom.stamp_ns[0]) / 1e9
            keep = (t_s < hole_s[0]) | (t_s > hole_s[1])
        stamps = phantom.stamp_ns[keep]
        logs = RecordedLogs()
        # The logging PC's clock behind by shift_ms; the recorder receives 1 ms after the state.
        logs.phantom_stamp_ns = (stamps - round(shift_ms * 1e6)).tolist()
        logs.phantom_log_ns = (stamps + 1_000_000).tolist()
        logs.phantom_q = [tuple(q) for q in phantom.q[keep]]
        logs.phantom_models = {model}
        logs.coil_stamp_ns = coil.stamp_ns.tolist()
        logs.coil_q = [tuple(q) for q in coil.q]
        logs.coil_models = {"ur5"}
        logs.track_goal_ns = [window[0], window[1]]
        # The tracker sees the head at 30 Hz in a frame of its own.
        t = phantom.stamp_ns[::17]
        X = make_transform(Rotation.from_rotvec([0.05, 0.1, 0.0]).as_matrix(), [0.0, 0.01, 0.0])
        T = invert(T_BASE_CAM) @ head_poses(phantom.q[::17], cal) @ X
        logs.tracker_stamp_ns = t.tolist()
        logs.tracker_T = list(T)
        logs.tracker_reference_ns = [int(t[0])] * t.size
        return logs

    return make


def test_a_clean_recording_is_evaluated(logs_of):
    out = judge(logs_of(), calibration(), T_BASE_CAM)
    assert out["evaluated"], out.get("refused")
    assert abs(out["clock"]["tracker_behind_phantom_ms"]) < 3.0
    assert out["coil_error"]["lag_ms"] == pytest.approx(30.0, abs=3.0)
    assert out["head_error"]["fitted_offset"]["position"]["rms_mm"] < 1e-6


def test_a_phantom_clock_behind_by_60_ms_is_refused(logs_of):
    out = judge(logs_of(shift_ms=60.0), calibration(), T_BASE_CAM)
    assert not out["evaluated"] and "coil_error" not in out
    assert "clock_offset" in [f["kind"] for f in out["findings"] if f["fatal"]]
    # (the tracker's 30 Hz poses resolve the lag to about a quarter frame)
    assert out["clock"]["tracker_behind_phantom_ms"] == pytest.approx(60.0, abs=10.0)
    assert "two clocks disagree" in out["refused"]


def test_a_phantom_clock_ahead_is_refused_by_receipt(logs_of):
    out = judge(logs_of(shift_ms=-40.0), calibration(), T_BASE_CAM)
    assert not out["evaluated"]
    assert "from the recorder's receive times" in out["refused"]


def test_another_robot_model_is_refused(logs_of):
    out = judge(logs_of(model="ur3"), calibration(), T_BASE_CAM)
    assert not out["evaluated"] and "phantom robot log is of a ur3" in out["refused"]


def test_a_gap_is_named_and_interpolated_within_its_uncertainty(logs_of):
    out = judge(logs_of(hole_s=(6.0, 6.5)), calibration(), T_BASE_CAM)
    assert out["evaluated"]
    gap = [f for f in out["findings"] if f["kind"] == "gap"]
    assert gap and "1 gap(s)" in gap[0]["detail"] and "504 ms" in gap[0]["detail"]
    clean = judge(logs_of(), calibration(), T_BASE_CAM)["coil_error"]
    holed = out["coil_error"]
    diff = abs(holed["position"]["rms_mm"] - clean["position"]["rms_mm"])
    assert holed["interpolated_fraction"] > 0.02
    assert diff <= 2 * holed["predicted_sigma"]["all"]["rms_mm"] + 1e-4
