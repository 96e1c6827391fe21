"""Is the phantom log fit to judge by (services/evaluation/checks.py)."""

from __future__ import annotations

import numpy as np

from tmsbot.services.evaluation import checks


def test_stamps_ahead_of_their_receipt_are_a_clock_offset():
    stamps = np.arange(0, 10**9, 8 * 10**6, dtype=np.int64)
    found, median = checks.receipt_findings(stamps, stamps + 2 * 10**6)
    assert found == [] and median == 2.0
    found, median = checks.receipt_findings(stamps + 3 * 10**9, stamps + 2 * 10**6)
    assert [f.kind for f in found] == ["clock_offset"] and found[0].fatal
    assert "-2998.0 ms from the recorder's receive times" in found[0].detail
    found, _ = checks.receipt_findings(stamps, stamps + 300 * 10**6)  # late, not impossible
    assert [(f.kind, f.fatal) for f in found] == [("late_log", False)]


def test_a_tracker_out_of_step_with_the_phantom_is_a_clock_offset():
    assert checks.motion_findings(3.0) == []
    (f,) = checks.motion_findings(-60.0)
    assert f.kind == "clock_offset" and f.fatal and "-60.0 ms behind" in f.detail
    (f,) = checks.motion_findings(None)
    assert f.kind == "clock_unchecked" and not f.fatal


def test_gaps_are_named_and_a_log_of_gaps_is_refused():
    t = np.arange(0, 10 * 10**9, 8 * 10**6, dtype=np.int64)
    holed = t[(t < 2 * 10**9) | (t > 2.5 * 10**9)]
    (f,) = checks.gap_findings(holed, (0, 10 * 10**9))
    assert f.kind == "gap" and not f.fatal and "1 gap(s)" in f.detail and "at 1.99 s" in f.detail
    sparse = t[(t < 10**9) | (t > 9 * 10**9)]
    found = checks.gap_findings(sparse, (0, 10 * 10**9))
    assert found[-1].fatal and "missing 80 %" in found[-1].detail


def test_another_robot_model_is_refused():
    assert checks.model_findings({"ur5"}, "ur5", "phantom robot") == []
    (f,) = checks.model_findings({"ur3"}, "ur5", "phantom robot")
    assert f.kind == "model" and f.fatal and "of a ur3, the calibration of a ur5" in f.detail
