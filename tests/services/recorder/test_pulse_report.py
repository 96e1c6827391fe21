"""Tests of services/recorder/pulse_report.py: the pulses section from known pulses."""

import numpy as np

from tmsbot.schemas import Header, Pose
from tmsbot.schemas.stimulation import Pulse, PulseError, StimulatorState
from tmsbot.schemas.tracking import SimTruth
from tmsbot.services.recorder.pulse_report import (
    interval_errors_ms,
    pulse_summary,
    split_messages,
    truth_at_pulses,
)

MS = 1_000_000
T0 = 1_766_000_000_000_000_000


def pulse(i, late_ms=0.0, held_ms=0.0, reason="", mm=0.3, deg=0.2, on=True, shift_ms=0.0):
    """Pulse ``i`` of a 50 Hz train; ``shift_ms``: the schedule's shift by earlier holds."""
    due = T0 + i * 20 * MS + round(shift_ms * MS)
    return Pulse(
        header=Header(stamp_ns=due + round(late_ms * MS), seq=i, frame_id="head"),
        index=i, protocol="itbs", backend="sim", intensity_pct_mso=50, planned_index=i,
        train=0, due_ns=due, planned_ns=T0 + i * 20 * MS, held_ms=held_ms,
        hold_reason=reason, enabled=on, on_target=on, tracking_state="TRACKING",
        error=PulseError(distance_mm=mm, target_error_mm=mm / 2, angular_error_deg=deg,
                         twist_error_deg=-deg, rotation_deg=deg),
    )  # fmt: skip


def test_counts_errors_holds_and_timing():
    rng = np.random.default_rng(11)
    late = rng.uniform(0.0, 0.5, 20)
    mm = rng.uniform(0.1, 0.9, 20)
    # Pulse 7 waited 30 ms off target: it and every later pulse are 30 ms late on the plan.
    shift = np.where(np.arange(20) >= 7, 30.0, 0.0)
    pulses = [pulse(i, late_ms=late[i], mm=mm[i], shift_ms=shift[i]) for i in range(20)]
    pulses[7] = pulse(7, late[7], held_ms=30.0, reason="off_target", mm=mm[7], shift_ms=30.0)
    pulses[19] = pulse(19, late_ms=late[19], mm=2.5, on=False, shift_ms=30.0)
    s = pulse_summary(pulses, [])
    assert s["count"] == 20 and s["on_target_fraction"] == 0.95
    assert s["fired_while_disabled"] == 1 and s["while_lost"] == 0
    mm_all = np.r_[mm[:19], 2.5]
    np.testing.assert_allclose(s["error_mm"]["rms"], np.sqrt(np.mean(mm_all**2)), atol=1e-4)
    assert s["error_mm"]["max"] == 2.5 and s["held_back_pulses"] == {"off_target": 1}
    np.testing.assert_allclose(s["lateness_ms"]["max"], late.max(), atol=1e-4)
    # Interval errors skip the pair across the hold (pulse 7 waited): 18 pairs of 19.
    errors = interval_errors_ms(pulses)
    assert errors.size == 18
    expected = np.delete(np.diff(late), 6)
    np.testing.assert_allclose(errors, expected, atol=1e-6)
    np.testing.assert_allclose(s["interval_error_ms"]["p99"], np.percentile(abs(expected), 99),
                               atol=1e-4)  # fmt: skip


def test_truth_scores_each_pulse_at_the_nearest_sample_and_bad_payloads_are_counted():
    pulses = [pulse(i) for i in range(3)]
    eye = Pose.from_matrix(np.eye(4))
    truth = [
        SimTruth(header=Header(stamp_ns=T0 + k * 15 * MS, seq=k, frame_id="base"),
                 T_base_head=eye, T_base_cam=eye, T_base_flange=eye, T_base_coil=eye,
                 T_cam_head=eye, coil_error_mm=float(k), coil_error_deg=0.1 * k)
        for k in range(5)
    ]  # fmt: skip
    mm, deg = truth_at_pulses(pulses, truth)
    # Pulses at 0, 20, 40 ms; truth at 0, 15, 30, 45, 60 ms.
    np.testing.assert_allclose(mm, [0, 1, 3])
    state = StimulatorState(header=Header(stamp_ns=T0, seq=0, frame_id="none"), state="done",
                            backend="sim", held_back={"lost": 2})  # fmt: skip
    messages = [("tmsbot/bench/stimulator/pulse", p.to_json()) for p in pulses]
    messages += [("tmsbot/bench/stimulator/state", state.to_json()),
                 ("tmsbot/bench/sim/truth/state", truth[0].to_json()),
                 ("tmsbot/bench/stimulator/pulse", b'{"header": 1}')]  # fmt: skip
    got, states, truths, invalid = split_messages(messages)
    assert len(got) == 3 and len(states) == 1 and len(truths) == 1 and invalid == 1
    s = pulse_summary(got, states, truth)
    assert s["session"]["held_back"] == {"lost": 2} and s["truth_error_mm"]["max"] == 3.0
    assert pulse_summary([]) == {"count": 0}


def test_plot_pulses_writes_a_png(tmp_path):
    from tmsbot.services.recorder.pulse_report import plot_pulses

    pulses = [pulse(i, mm=0.2 + 0.01 * i) for i in range(10)]
    pulses[4] = pulse(4, held_ms=40.0, reason="lost", mm=2.0, on=False)
    out = plot_pulses(pulses, tmp_path / "pulses.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000
