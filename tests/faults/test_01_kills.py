"""SIGKILL each service while tracking: restarted, the arm holds meanwhile, tracking resumes."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from fault_stack import MAX_JUMP_MM, arm_speeds, coil_travel_mm, first_still_ns, now_ns

pytestmark = [pytest.mark.faults, pytest.mark.slow]

#: What an operator must do after the restart: a restarted head-tracker builds a new head
#: reference (a new head frame H: the taught target no longer applies, by design); a restarted
#: compensator starts in hold with no target.
REENGAGE = {"head-tracker": "teach", "motion-compensator": "teach"}
#: Services whose loss breaks the loop (the arm must stand still until they are back).
CHAIN = ("camera", "head-tracker", "motion-compensator", "ik-solver", "robot-driver")


@pytest.mark.parametrize(
    "process",
    ["camera", "head-tracker", "motion-compensator", "ik-solver", "robot-driver", "recorder"],
)
def test_sigkill_service_restarts_and_tracking_resumes(stack, record, process):
    row, t0 = stack.begin(f"SIGKILL {process}")
    old_path = None
    if process == "recorder":
        old_path = Path(stack.watch.beat("recorder")[1].detail["path"])
    old_pid = stack.pid(process)
    stack.kill_group(old_pid, signal.SIGKILL)
    new_pid = stack.wait_restarted(process, old_pid)
    t_back = now_ns()
    if process in CHAIN:
        # Still by the joints' positions too, not by their reported velocity alone, and on
        # the simulator's clock (stamps), not on this process's receive times (see arm_speeds
        # and Watch.stamped: either let motion before the stop count as drift after it).
        still = first_still_ns(arm_speeds(stack.watch.stamped("joint_stamps", t0, t_back)))
        row.note = f"loop broken {(t_back - t0) / 1e9:.1f} s"
        assert still is not None, f"the arm never stood still while {process} was down"
        # until the first goal after the arm stopped: the loop is whole again from there
        goals = [g.header.stamp_ns for _, g in stack.watch.since("goals", t0)]
        t_resume = min([t for t in goals if t >= still], default=now_ns())
        drift = coil_travel_mm(stack.watch.stamped("truth", still, t_resume))
        row.note += f", held {(t_resume - still) / 1e9:.1f} s"
        row.note += f", drift after hold {drift:.2f} mm"
        assert drift < 1.0, f"the coil moved {drift:.2f} mm after the arm stood still"
    row = record(stack.finish(row, t0, t_back, reengage=REENGAGE.get(process)))
    assert new_pid != old_pid
    assert row.survived, row.note
    assert row.coil_jump_mm < MAX_JUMP_MM
    assert not stack.contacts(t0)
    if process == "recorder":
        from tmsbot.services.recorder.reader import RecordingReader

        new_path = Path(stack.watch.beat("recorder")[1].detail["path"])
        assert new_path != old_path, "the restarted recorder reopened the killed one's file"
        reader = RecordingReader(old_path)
        n = sum(1 for _ in reader.messages())
        row.note += f"; killed file: {n} msgs, {reader.chunks} chunks, truncated={reader.truncated}"
        assert n > 0 and reader.truncated
        time.sleep(1.0)
        assert new_path.exists() and new_path.stat().st_size > 0


def test_still_is_judged_by_the_joint_positions_too():
    """An arm that hops from set-point to set-point reporting 0 rad/s is not still; it is once
    its positions stop (the drift window of the kills opens there, not at the first 0)."""
    period_ns = 8_000_000
    q, states = np.zeros(6), []
    for k in range(100):
        if k < 50:
            q = q + 1e-4  # 12.5 mrad/s, while every state reports 0.0 rad/s
        states.append((k * period_ns, 0.0, q.copy()))
    assert first_still_ns([(t, qd) for t, qd, _ in states]) == 0
    assert first_still_ns(arm_speeds(states)) == 50 * period_ns
