"""Tests of services/ik_solver/node.py: a real ik-solver process answers goals on the bus."""

import asyncio
import time

import numpy as np

from tmsbot.schemas import CoilGoal, JointCommand, JointState, Pose
from tmsbot.services.bus import Bus
from tmsbot.services.ik_solver.kinematics import forward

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
