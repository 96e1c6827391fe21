"""Tests of services/stimulator/schedule.py: fire, hold back, skip, pause, resume, abort."""

import pytest

from tmsbot.services.stimulator import protocols
from tmsbot.services.stimulator.schedule import Schedule

MS = 1_000_000


def run(schedule, t_end_ns, gate, step_ns=MS):
    """Step a schedule every ``step_ns``; ``gate(t)`` -> (open, reason). Returns fired Dues."""
    fired = []
    t = schedule.start_ns
    while t <= t_end_ns and schedule.state in ("running", "paused"):
        open_, reason = gate(t)
        due = schedule.step(t, open_, reason)
        if due is not None:
            fired.append((t, due))
            schedule.fired_one()
        t += step_ns
    return fired


def test_open_gate_fires_every_pulse_on_time():
    s = Schedule(protocols.itbs(50, n_trains=2))
    s.start(1000 * MS)
    fired = run(s, 1000 * MS + 12_000 * MS, lambda t: (True, ""))
    assert s.state == "done" and s.fired == 60 and len(fired) == 60
    assert all(t == due.due_ns == due.planned_ns for t, due in fired)


def test_held_pulse_waits_and_the_train_moves_with_it():
    s = Schedule(protocols.itbs(50, n_trains=1))
    s.start(0)
    # Closed from 100 ms to 250 ms: pulse 3 (due at 200 ms) waits until 250 ms.
    fired = run(s, 3000 * MS, lambda t: (not 100 * MS <= t < 250 * MS, "off_target"))
    assert s.fired == 30 and s.held_back == {"off_target": 1} and not s.skipped
    t3, d3 = fired[3]
    assert t3 == 250 * MS and d3.held_ns == 50 * MS and d3.hold_reason == "off_target"
    # The burst keeps its 20 ms spacing after the hold, shifted by 50 ms.
    assert [t for t, _ in fired[3:6]] == [250 * MS, 270 * MS, 290 * MS]
    assert fired[6][0] == 450 * MS and s.shift_ns == 50 * MS


def test_skip_policy_drops_pulses_and_keeps_the_clock():
    s = Schedule(protocols.itbs(50, n_trains=1), hold_policy="skip")
    s.start(0)
    fired = run(s, 3000 * MS, lambda t: (not 190 * MS <= t < 250 * MS, "lost"))
    assert s.fired == 27 and s.skipped == {"lost": 3} and s.state == "done"
    assert fired[3][0] == 400 * MS and s.shift_ns == 0


def test_pause_moves_the_rest_and_abort_ends():
    s = Schedule(protocols.single_pulses(1.0, 5, 30))
    s.start(0)
    assert s.step(0, True) is not None
    s.fired_one()
    s.pause(500 * MS)
    assert s.step(1000 * MS, True) is None  # paused: nothing due
    s.resume(1700 * MS)
    assert s.next_due_ns() == 2200 * MS
    assert s.step(2199 * MS, True) is None and s.step(2200 * MS, True).index == 1
    s.fired_one()
    s.abort(2300 * MS, "operator")
    assert s.state == "aborted" and s.next_due_ns() is None and s.step(9999 * MS, True) is None
    with pytest.raises(ValueError, match="cannot start a schedule that is aborted"):
        s.start(0)
