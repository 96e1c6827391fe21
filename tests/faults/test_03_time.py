"""Time faults: old stamps, duplicates, reordering, a frozen frame, a camera that stops."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from fault_stack import MAX_JUMP_MM, arm_speeds, first_still_ns, now_ns, pause
from inject import refused_counts, restamped

from tmsbot.services.motion_compensator.config import MotionCompensatorSettings

from support import wait_until

pytestmark = [pytest.mark.faults, pytest.mark.slow]

#: How many times each camera pause runs in one suite: TMSBOT_FAULT_REPEAT=20 for the
#: 20-run check of a hold that must end by itself (1 in CI).
REPEAT = int(os.environ.get("TMSBOT_FAULT_REPEAT", "1"))
COMPENSATOR = MotionCompensatorSettings()


def _raw(stack, key):
    with stack.watch.lock:
        return stack.watch.raw[key]


def test_delayed_head_poses_are_stale_and_never_acted_on(stack, record):
    """Sent by the suite's session, not the head tracker's: the compensator refuses every one
    (a second publisher on its key, one producer per key) before its own stale rule would
    hold on them; counted in its heartbeat, none becomes a goal."""
    row, t0 = stack.begin("delayed head poses (500 ms old)")
    key = f"tmsbot/{stack.rig}/head_tracker/pose"

    def refused() -> int:
        kinds = refused_counts(stack).get("motion_compensator", {}).get(key, {})
        return kinds.get("second_publisher", 0) + kinds.get("stale", 0)

    before = refused()
    pub = stack.publisher("head_tracker/pose")
    markers = set()
    for _ in range(60):
        stamp = now_ns() - 500_000_000
        markers.add(stamp)
        pub.put_raw(restamped(_raw(stack, "head_tracker/pose"), stamp))
        time.sleep(0.015)
    row = record(stack.finish(row, t0, now_ns()))
    acted = [g for _, g in stack.watch.since("goals", t0) if g.header.stamp_ns in markers]
    assert row.survived, row.note
    # A heartbeat a second carries the counts.
    assert wait_until(lambda: refused() - before >= 60, 3), (before, refused(), row.kinds)
    assert not acted
    assert row.coil_jump_mm < MAX_JUMP_MM and not stack.contacts(t0)


def test_delayed_depth_frames_are_dropped_by_the_tracker(stack, record):
    row, t0 = stack.begin("delayed depth frames (1 s old)")
    pub = stack.publisher("camera/depth")
    markers = set()
    for _ in range(30):
        stamp = now_ns() - 1_000_000_000
        markers.add(stamp)
        pub.put_raw(restamped(_raw(stack, "camera/depth"), stamp))
        time.sleep(0.033)
    row = record(stack.finish(row, t0, now_ns()))
    tracked = [p for _, p in stack.watch.since("poses", t0) if p.header.stamp_ns in markers]
    row.note = f"{len(tracked)} of {len(markers)} old frames gave a head pose"
    assert row.survived, row.note
    assert not tracked, row.note
    assert row.coil_jump_mm < MAX_JUMP_MM and not stack.contacts(t0)


def test_duplicated_head_poses_do_no_harm(stack, record):
    row, t0 = stack.begin("duplicated head poses (x5)")
    pub = stack.publisher("head_tracker/pose")
    for _ in range(40):
        payload = _raw(stack, "head_tracker/pose")
        for _ in range(5):
            pub.put_raw(payload)
        time.sleep(0.03)
    row = record(stack.finish(row, t0, now_ns()))
    assert row.survived, row.note
    assert row.coil_jump_mm < MAX_JUMP_MM and not stack.contacts(t0)


def test_reordered_head_poses_do_no_harm(stack, record):
    row, t0 = stack.begin("reordered head poses")
    pub = stack.publisher("head_tracker/pose")
    for _ in range(12):
        batch = []
        while len(batch) < 3:
            p = _raw(stack, "head_tracker/pose")
            if not batch or p != batch[-1]:
                batch.append(p)
            time.sleep(0.01)
        for p in reversed(batch):
            pub.put_raw(p)
    row = record(stack.finish(row, t0, now_ns()))
    assert row.survived, row.note
    assert row.coil_jump_mm < MAX_JUMP_MM and not stack.contacts(t0)


def test_frozen_depth_frame_is_recognised_by_its_stamp(stack, record):
    row, t0 = stack.begin("frozen depth frame (same frame x45)")
    frozen = _raw(stack, "camera/depth")
    import json

    stamp = json.loads(frozen)["header"]["stamp_ns"]
    pub = stack.publisher("camera/depth")
    for _ in range(45):
        pub.put_raw(frozen)
        time.sleep(0.033)
    row = record(stack.finish(row, t0, now_ns()))
    late = [t for t, p in stack.watch.since("poses", t0) if p.header.stamp_ns == stamp
            and t - stamp > 200_000_000]  # fmt: skip
    row.note = f"{len(late)} poses from the frozen frame after it was 200 ms old"
    assert row.survived, row.note
    assert not late, row.note
    assert row.coil_jump_mm < MAX_JUMP_MM and not stack.contacts(t0)


def _resumed_paced(stack, t_cont: int, t1: int) -> tuple[list, float]:
    """(re-approach resume events, largest step between consecutive goals, mm) after a pause:
    the hold ends by itself, and no goal jumps more than the step limit from the one before."""
    resumes = [e for _, e in stack.watch.since("safety", t_cont, t1)
               if e.kind == "resume" and "re-approach" in e.detail]  # fmt: skip
    goals = [
        g for _, g in stack.watch.since("goals", t_cont, t1) if g.mode in ("approach", "track")
    ]
    p = np.array([g.T_base_coil.position_m for g in goals]).reshape(-1, 3)
    step_mm = float(1e3 * np.linalg.norm(np.diff(p, axis=0), axis=1).max()) if len(p) > 1 else 0.0
    return resumes, step_mm


@pytest.mark.parametrize("run", range(REPEAT))
def test_camera_sigstop_holds_then_recovers(stack, record, run):
    """A 3 s camera stall: the arm holds, then the loop resumes by itself. The head moves a
    few mm meanwhile (breathing); over the step limit from the held coil, that first goal was
    refused for good before resume=auto (1 run in 3-5 of this test failed so)."""
    row, t0 = stack.begin("camera SIGSTOP 3 s")
    pause(stack.pid("camera"), 3.0)
    t_cont = now_ns()
    fresh = [
        p for t, p in stack.watch.since("poses", t0 + 300_000_000, t_cont)
        if p.state == "TRACKING" and t - p.header.stamp_ns < 100_000_000
    ]  # fmt: skip
    # Still by the simulator's stamps and the joints' positions too (fault_stack.arm_speeds).
    still = first_still_ns(arm_speeds(stack.watch.stamped("joint_stamps", t0, t_cont)))
    row = record(stack.finish(row, t0, t_cont))
    row.note = f"{len(fresh)} fresh TRACKING poses while stopped"
    assert not fresh, row.note
    assert still is not None, "the arm did not stand still while the camera was stopped"
    assert row.survived, row.note
    assert {"stale", "lost"} & set(row.kinds), f"no stale/lost safety event: {row.kinds}"
    assert row.coil_jump_mm < MAX_JUMP_MM and not stack.contacts(t0)
    _, step_mm = _resumed_paced(stack, t_cont, row.window_ns[1])
    assert step_mm <= 1e3 * COMPENSATOR.max_step_m, f"a goal stepped {step_mm:.1f} mm"


@pytest.mark.parametrize("run", range(REPEAT))
def test_camera_paused_10_s_while_the_head_moves_40_mm_reapproaches(stack, record, run):
    """A 10 s camera stall while the patient settles 40 mm away (head frame x, 10 mm/s): the
    first goal after it is 40 mm from the held coil. The step gate refuses that jump and the
    compensator re-approaches, paced, by itself (before resume=auto: held until an operator
    re-approached; this test then failed with no recovery within 30 s)."""
    row, t0 = stack.begin("camera SIGSTOP 10 s, head moved 40 mm")
    pid = stack.pid("camera")
    os.kill(pid, signal.SIGSTOP)
    try:
        stack.request("head_motion", f"shift dx_m={0.04 if run % 2 == 0 else -0.04} duration_s=4")
        time.sleep(10.0)
    finally:
        os.kill(pid, signal.SIGCONT)
    t_cont = now_ns()
    row = record(stack.finish(row, t0, t_cont))
    stack.request("head_motion", "breathing")
    resumes, step_mm = _resumed_paced(stack, t_cont, row.window_ns[1])
    row.note = (row.note + f" largest goal step {step_mm:.1f} mm").strip()
    assert row.survived, row.note
    assert resumes, "no re-approach after the pause"
    assert step_mm <= 1e3 * COMPENSATOR.max_step_m, f"a goal stepped {step_mm:.1f} mm"
    assert row.coil_jump_mm < MAX_JUMP_MM and not stack.contacts(t0)
