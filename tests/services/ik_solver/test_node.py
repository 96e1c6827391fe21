"""Tests of services/ik_solver/node.py: a real ik-solver process answers goals on the bus."""

import asyncio
import time

import numpy as np

from tmsbot.robot import forward
from tmsbot.schemas import CoilGoal, Header, JointCommand, JointState, Pose
from tmsbot.services.bus import Bus
from tmsbot.services.ik_solver.config import IkSolverSettings
from tmsbot.services.ik_solver.node import IkSolverService

Q_HOME = np.array([0.3, -1.4, 1.6, -1.8, -1.57, 0.2])
T_FLANGE_COIL = np.eye(4)
T_FLANGE_COIL[2, 3] = 0.05


async def ask(bus, goal_pub, state_pub, sub, T_base_coil, q_state, stamp_ns=None, mode="track"):
    now = time.time_ns()
    state_pub.put(JointState(header=state_pub.header(now, "joints"), position_rad=tuple(q_state)))
    await asyncio.sleep(0.05)
    goal = CoilGoal(
        header=goal_pub.header(stamp_ns or now, "base", source_stamp_ns=stamp_ns or now),
        T_base_coil=Pose.from_matrix(T_base_coil),
        T_flange_coil=Pose.from_matrix(T_FLANGE_COIL),
        mode=mode,
    )
    goal_pub.put(goal)
    command = await sub.get(timeout=5)
    assert command.goal_seq == goal.header.seq
    return goal, command


def test_ik_solver_process_answers_goals(listen_settings, port, processes):
    async def main():
        async with Bus(listen_settings, "test") as bus:
            sub = bus.subscribe("ik_solver/joint_command", JointCommand)
            health = bus.subscribe("ik_solver/health")
            goal_pub = bus.publisher("motion_compensator/goal")
            state_pub = bus.publisher("robot_driver/joint_state")
            processes.tmsbot(
                "run", "ik-solver", "-e", f"tcp/127.0.0.1:{port}", "-l", "tcp/127.0.0.1:0"
            )
            await health.get(timeout=20)
            await asyncio.gather(goal_pub.wait_matched(10), state_pub.wait_matched(10))

            # A goal slightly away from the current pose: solved, nearest to the current joints.
            q_goal = Q_HOME + 0.02
            T_goal = forward(q_goal, "ur5") @ T_FLANGE_COIL
            goal, command = await ask(bus, goal_pub, state_pub, sub, T_goal, Q_HOME)
            assert command.status == "ok", command.detail
            np.testing.assert_allclose(command.position_rad, q_goal, atol=1e-9)
            assert command.header.source_stamp_ns == goal.header.source_stamp_ns
            assert command.goal_source == "motion_compensator"

            # A stale goal is held, never solved.
            stale = time.time_ns() - 2_000_000_000
            _, command = await ask(bus, goal_pub, state_pub, sub, T_goal, Q_HOME, stamp_ns=stale)
            assert command.status == "hold" and "stale goal" in command.detail

            # Two metres away: unreachable.
            T_far = T_goal.copy()
            T_far[:3, 3] = (2.0, 0.0, 0.5)
            _, command = await ask(bus, goal_pub, state_pub, sub, T_far, Q_HOME)
            assert command.status == "unreachable"

            # A goal whose nearest solution is a big jump while tracking: held, not flipped.
            q_far = Q_HOME + np.array([1.2, 0.0, 0.0, 0.0, 0.0, 0.0])
            T_jump = forward(q_far, "ur5") @ T_FLANGE_COIL
            _, command = await ask(bus, goal_pub, state_pub, sub, T_jump, Q_HOME)
            assert command.status == "hold" and "rad away" in command.detail
            # ... but calibration goals may move that far.
            _, command = await ask(bus, goal_pub, state_pub, sub, T_jump, Q_HOME, mode="calibrate")
            assert command.status == "ok"

            # Malformed goals are counted and dropped; the service keeps answering.
            goal_pub.put_raw(b'{"header": {"stamp_ns": 1}}')
            await asyncio.sleep(0.2)
            _, command = await ask(bus, goal_pub, state_pub, sub, T_goal, Q_HOME)
            assert command.status == "ok"
            beat = await health.get(timeout=3)
            beat = await health.get(timeout=3)
            assert sum(beat.invalid.values()) >= 1

    asyncio.run(main())


class _Headers:
    """The publisher's part answer() uses: numbered headers."""

    def __init__(self) -> None:
        self.seq = 0

    def header(self, stamp_ns, frame_id, source_stamp_ns=0):
        self.seq += 1
        return Header(
            stamp_ns=stamp_ns, seq=self.seq, frame_id=frame_id, source_stamp_ns=source_stamp_ns
        )


def test_answer_solves_once_and_tells_unreachable_from_limits():
    """answer() without a bus: ok (the nearest solution, also after the tool offset changes),
    unreachable (no solution) and limits (solutions, none inside) from the one solve."""

    def service(**kw):
        svc = IkSolverService(IkSolverSettings(**kw), None)
        svc.pub = _Headers()
        return svc

    now = time.time_ns()
    state = JointState(
        header=Header(stamp_ns=now, seq=0, frame_id="joints"), position_rad=tuple(Q_HOME)
    )

    def goal(T_base_coil, T_flange_coil=T_FLANGE_COIL):
        return CoilGoal(
            header=Header(stamp_ns=now, seq=1, frame_id="base", source_stamp_ns=now),
            T_base_coil=Pose.from_matrix(T_base_coil),
            T_flange_coil=Pose.from_matrix(T_flange_coil),
        )

    svc = service()
    q_goal = Q_HOME + 0.05
    for T_flange_coil in (T_FLANGE_COIL, np.eye(4), T_FLANGE_COIL):
        T = forward(q_goal, T_flange_tool=T_flange_coil)
        command = svc.answer(goal(T, T_flange_coil), "motion_compensator", state, now)
        assert command.status == "ok"
        np.testing.assert_allclose(command.position_rad, q_goal, atol=1e-9)
    far = np.eye(4)
    far[:3, 3] = (2.0, 0.0, 0.3)
    command = svc.answer(goal(far), "motion_compensator", state, now)
    assert command.status == "unreachable" and command.position_rad is None
    narrow = service(joint_limits_rad=((2.0, 2.1),) + ((-6.2832, 6.2832),) * 5)
    command = narrow.answer(goal(forward(q_goal, T_flange_tool=T_FLANGE_COIL)), "x", state, now)
    assert command.status == "limits" and command.position_rad is None
