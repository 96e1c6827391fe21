"""Motion faults: an unreachable goal, a head faster than allowed, a target inside the head.

The target inside the head runs last: if the coil touches the head, the protective stop it
causes must not decide the other faults.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from fault_stack import MAX_JUMP_MM, now_ns

from tmsbot.schemas import CoilGoal, Header, OperatorRequest, Pose

pytestmark = [pytest.mark.faults, pytest.mark.slow]

#: TMSBOT_FAULT_REPEAT=N runs the head faster than allowed N times in one suite.
REPEAT = int(os.environ.get("TMSBOT_FAULT_REPEAT", "1"))


def test_unreachable_goal_from_a_second_session_is_refused(stack, record):
    """Goals 1.4 m from the base (the UR5 reaches 0.85 m), published on the ik-solver's input
    from the suite's own session: the key is the compensator's (one producer per key), so the
    ik-solver refuses every one as a second publisher and the arm never reaches for them (its
    unreachable hold is tests/services/ik_solver's)."""
    row, t0 = stack.begin("unreachable goal (ik input, second publisher)")
    pub = stack.publisher("motion_compensator/goal")
    T = np.eye(4)
    T[:3, 3] = (0.95, 0.6, 0.85)
    for i in range(50):
        stamp = now_ns()
        pub.put(CoilGoal(header=Header(stamp_ns=stamp, seq=i, frame_id="base"),
                         T_base_coil=Pose.from_matrix(T), T_flange_coil=Pose.from_matrix(np.eye(4)),
                         mode="track"))  # fmt: skip
        time.sleep(0.02)
    row = record(stack.finish(row, t0, now_ns()))
    assert "second_publisher" in row.kinds, f"safety kinds seen: {row.kinds}"
    assert "unreachable" not in row.kinds, f"a forged goal reached the IK: {row.kinds}"
    assert row.survived, row.note
    assert row.coil_jump_mm < MAX_JUMP_MM and not stack.contacts(t0)


@pytest.mark.parametrize("run", range(REPEAT))
def test_head_faster_than_allowed_holds_with_speed(stack, record, run):
    """The simulated head turns at up to ~135 deg/s, above the compensator's 90 deg/s gate:
    the arm holds (or backs off when the tracked head comes closer), and the coil never
    touches the head. A contact followed by a protective stop once passed this test."""
    row, t0 = stack.begin("head faster than allowed")
    stack.request("head_motion", "sudden_turns turn_s=0.25")  # 18 deg turns peak ~135 deg/s
    time.sleep(4.0)
    stack.request("head_motion", "breathing")
    time.sleep(0.5)
    row = record(stack.finish(row, t0, now_ns(), reengage="approach"))
    assert "speed" in row.kinds, f"safety kinds seen: {row.kinds}"
    contacts = stack.contacts(t0)
    assert not contacts, f"the coil touched the head: {[c.detail for c in contacts]}"
    assert row.survived, row.note


def test_target_inside_the_head_holds_with_proximity(stack, record):
    """Teach a coil pose 30 mm inside the head (the target's z points into it), then approach."""
    row, t0 = stack.begin("target 30 mm inside the head")

    async def truth():
        return await stack.operator.truth.get(timeout=2)

    now = stack.call(truth(), 5)
    T = now.T_base_target.to_matrix()
    T_inside = T.copy()
    T_inside[:3, 3] += T[:3, 2] * 0.030
    stack.operator.requests.put(OperatorRequest(
        header=stack.operator.requests.header(now.header.stamp_ns, "base"),
        action="teach_target", T_base_coil=Pose.from_matrix(T_inside)))  # fmt: skip
    time.sleep(0.3)
    stack.request("approach")
    time.sleep(6.0)
    t_end = now_ns()
    clearance = stack.min_clearance_mm(t0, t_end)
    contacts = stack.contacts(t0, t_end)
    row = record(stack.finish(row, t0, t_end, reengage="teach"))
    row.note = f"min clearance {clearance:.1f} mm" if clearance is not None else "no clearance"
    assert not contacts, f"the coil touched the head: {[c.detail for c in contacts]}"
    assert "proximity" in row.kinds, f"safety kinds seen: {row.kinds}"
    assert row.survived, row.note
