"""The recorder's claim over the whole fault suite: every message on every key, none lost.

Runs last (file order): it stops the suite's stack, so the recordings are complete, counts the
sequence gaps of each fault's window in them, and asserts per fault what the recorder's own
heartbeat (``dropped``) and the files (``lost_gaps``) say.
"""

from __future__ import annotations

import pytest
from fault_stack import stop_running_stacks, window_gaps

pytestmark = [pytest.mark.faults, pytest.mark.slow]

#: Faults whose own nature loses messages, and how many seq gaps each may show: a killed
#: recorder records nothing until its successor has subscribed.
GAP_ALLOWANCE = {"SIGKILL recorder": None}
#: Faults whose own nature loses what the faulted service itself puts, and that service's key
#: chunk: a process stopped past its lease has its session closed by the router, and what it
#: puts after SIGCONT, before its session is back, reaches no one (the recorder included).
#: Gaps on every other key still count. Seen once in a clean-clone run at load 5-7 (g1,
#: 2026-12-24): 1 gap, before the suite named the key.
OWN_KEYS_MAY_GAP = {"ik-solver SIGSTOP 12 s (> lease)": "/ik_solver/"}


def judged_gaps(r) -> int | None:
    """A row's seq gaps, less those on its faulted service's own keys where that is allowed."""
    own = OWN_KEYS_MAY_GAP.get(r.fault)
    if r.lost_gaps is None or own is None:
        return r.lost_gaps
    return sum(g["missing"] for g in r.gap_streams if own not in g["key"])


def test_the_recorder_lost_nothing_in_any_fault(stack, fault_rows):
    stop_running_stacks()
    window_gaps(stack.recordings, fault_rows)
    rows = [r for r in fault_rows if r.window_ns[1]]
    assert rows, "no fault rows to judge"
    bad = []
    for r in rows:
        allowed = GAP_ALLOWANCE.get(r.fault, 0)
        if r.lost_dropped is None or r.lost_dropped > 0:
            bad.append(f"{r.fault}: the recorder dropped {r.lost_dropped}")
        gaps = judged_gaps(r)
        if allowed is not None and (gaps is None or gaps > allowed):
            where = "; ".join(
                f"{g['key']} ({g['publisher']}): seq {g['seqs']}" for g in r.gap_streams
            )
            bad.append(f"{r.fault}: {gaps} seq gaps (allowed {allowed}): {where}")
    assert not bad, "; ".join(bad)


def test_only_the_faulted_services_own_keys_may_gap():
    """The allowance is narrow: a gap on the paused ik-solver's own key is not counted, one on
    any other key is (fails if OWN_KEYS_MAY_GAP matched every key)."""
    from fault_stack import Row

    r = Row("ik-solver SIGSTOP 12 s (> lease)", lost_gaps=3)
    r.gap_streams = [
        {"key": "tmsbot/sim/ik_solver/joint_command", "publisher": "a", "missing": 1, "seqs": "7"},
        {
            "key": "tmsbot/sim/motion_compensator/goal",
            "publisher": "b",
            "missing": 2,
            "seqs": "4-5",
        },
    ]
    assert judged_gaps(r) == 2
    assert judged_gaps(Row("SIGKILL camera", lost_gaps=3)) == 3
