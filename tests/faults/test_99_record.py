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
        if allowed is not None and (r.lost_gaps is None or r.lost_gaps > allowed):
            bad.append(
                f"{r.fault}: {r.lost_gaps} seq gaps (allowed {allowed}): "
                + "; ".join(r.gap_streams)
            )
    assert not bad, "; ".join(bad)
