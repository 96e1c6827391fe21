"""Tests of services/robot_driver/node.py: a real robot-driver process against a fake arm, and its
joint-limit hold on a stand-in."""

import asyncio
import time

import numpy as np
import pytest

from tmsbot.schemas import (
    EStop,
    Health,
    JointCommand,
    JointState,
    SafetyEvent,
    ServoCommand,
    Transform,
)
from tmsbot.services.bus import Bus

Q0 = np.array([0.3, -1.4, 1.6, -1.8, -1.57, 0.2])


def test_robot_driver_process_follows_holds_and_stops(listen_settings, port, processes):
    async def main():
        async with Bus(listen_settings, "test") as bus:
            servo = bus.subscribe("robot_driver/servo", ServoCommand, latest=False)
            events = bus.subscribe("robot_driver/safety", SafetyEvent)
            coil = bus.subscribe("robot_driver/coil_pose", Transform)
            health = bus.subscribe("robot_driver/health", Health)
            state_pub = bus.publisher("sim/joint_state")
            cmd_pub = bus.publisher("ik_solver/joint_command")
            estop_pub = bus.publisher("operator/estop")
            sim_safety = bus.publisher("sim/safety")
            processes.tmsbot(
                "run", "robot-driver", "-e", f"tcp/127.0.0.1:{port}", "-l", "tcp/127.0.0.1:0"
            )
            await health.get(timeout=20)
            await asyncio.gather(
                *(p.wait_matched(10) for p in (state_pub, cmd_pub, estop_pub, sim_safety))
            )
            q_arm = Q0.copy()
            running = True

            async def fake_arm():  # the arm sits where the last set-point put it
                nonlocal q_arm
                while running:
                    while (message := servo.poll()) is not None:
                        received.append(message)
                        q_arm = np.asarray(message.position_rad)
                    state_pub.put(
                        JointState(
                            header=state_pub.header(time.time_ns(), "joints"),
                            position_rad=tuple(q_arm),
                        )
                    )
                    await asyncio.sleep(0.008)

            received: list[ServoCommand] = []
            arm = asyncio.create_task(fake_arm())

            def command(q, stamp_ns=None, status="ok"):
                now = time.time_ns()
                cmd_pub.put(
                    JointCommand(
                        header=cmd_pub.header(stamp_ns or now, "joints", source_stamp_ns=now - 7),
                        status=status,
                        position_rad=None if q is None else tuple(q),
                    )
                )

            await asyncio.sleep(0.5)
            assert received, "no set-points while holding at the measured position"
            np.testing.assert_allclose(received[-1].position_rad, Q0, atol=1e-9)
            await coil.get(timeout=2)

            # An ok command is followed within the speed limit, carrying the source stamp.
            goal = Q0 + 0.05
            command(goal)
            await asyncio.sleep(1.5)  # ~60 mm of coil travel at the 80 mm/s coil speed limit
            np.testing.assert_allclose(received[-1].position_rad, goal, atol=1e-6)
            assert received[-1].header.source_stamp_ns > 0
            steps = np.abs(np.diff([m.position_rad for m in received], axis=0)).max()
            assert steps <= 1.5 * 0.008 * 1.01

            # Stale, not-ok and too-far commands: hold (no move toward them), one event each.
            n = len(received)
            command(goal + 0.1, stamp_ns=time.time_ns() - 1_000_000_000)
            assert (await events.get(timeout=2)).kind == "stale"
            command(goal + 0.1, status="unreachable")
            event = await events.get(timeout=2)
            assert (event.kind, event.action) == ("unreachable", "hold")
            command(goal + 1.0)
            assert (await events.get(timeout=2)).kind == "step"
            await asyncio.sleep(0.2)
            assert len(received) > n
            held = np.array([m.position_rad for m in received[n:]])
            np.testing.assert_allclose(held, np.broadcast_to(goal, held.shape), atol=1e-6)

            # The simulator saying a contact is over (action "resume") is not a stop.
            header = sim_safety.header(time.time_ns(), "none")
            sim_safety.put(
                SafetyEvent(header=header, source="sim", kind="contact", action="resume")
            )
            await asyncio.sleep(0.1)
            goal = goal - 0.01
            command(goal)
            await asyncio.sleep(0.5)
            np.testing.assert_allclose(received[-1].position_rad, goal, atol=1e-6)
            event = await events.get(timeout=2)  # the step hold is over: nothing else
            assert (event.kind, event.action) == ("resume", "resume")
            assert events.poll() is None

            # E-stop: the measured position once, then nothing until released.
            estop_pub.put(EStop(header=estop_pub.header(time.time_ns(), "none"), engaged=True))
            event = await events.get(timeout=2)
            assert (event.kind, event.action) == ("estop", "stop")
            await asyncio.sleep(0.1)
            n = len(received)
            command(goal + 0.05)
            await asyncio.sleep(0.4)
            assert len(received) == n, "set-points sent during an e-stop"
            estop_pub.put(EStop(header=estop_pub.header(time.time_ns(), "none"), engaged=False))
            assert (await events.get(timeout=2)).kind == "resume"
            # The command sent during the e-stop is stale by now: not followed.
            event = await events.get(timeout=2)
            assert (event.kind, event.action) == ("stale", "hold")
            await asyncio.sleep(0.2)
            assert len(received) > n
            np.testing.assert_allclose(received[-1].position_rad, goal, atol=1e-6)

            # No joint state: stop sending.
            running = False
            await arm
            await asyncio.sleep(0.3)
            event = await events.get(timeout=2)
            assert (event.kind, event.action) == ("stale", "stop")
            while servo.poll() is not None:
                pass
            await asyncio.sleep(0.3)
            assert servo.poll() is None
            await health.get(timeout=3)
            beat = await health.get(timeout=3)  # one beat surely after the stop
            assert beat.detail["stopped"] == "True" and beat.detail["safety_events"] != "0"

    asyncio.run(main())


def test_a_command_is_stepped_on_at_once_not_at_the_next_period(listen_settings, port, processes):
    """With a 100 ms control period, each command's first set-point leaves within 25 ms of the
    command (stepped on when it arrives): waiting for the next period would take 50 ms on
    average, and all five within 25 ms would happen by chance once in a thousand runs."""

    async def main():
        async with Bus(listen_settings, "test") as bus:
            servo = bus.subscribe("robot_driver/servo", ServoCommand, latest=False)
            health = bus.subscribe("robot_driver/health", Health)
            state_pub = bus.publisher("sim/joint_state")
            cmd_pub = bus.publisher("ik_solver/joint_command")
            processes.tmsbot(
                "run", "robot-driver", "-e", f"tcp/127.0.0.1:{port}", "-l", "tcp/127.0.0.1:0",
                "--set", "control_period_ms=100", "--set", "max_state_age_ms=1000",
            )  # fmt: skip
            await health.get(timeout=20)
            await asyncio.gather(state_pub.wait_matched(10), cmd_pub.wait_matched(10))

            async def fake_arm():
                while True:
                    header = state_pub.header(time.time_ns(), "joints")
                    state_pub.put(JointState(header=header, position_rad=tuple(Q0)))
                    await asyncio.sleep(0.008)

            arm = asyncio.create_task(fake_arm())
            await servo.get(timeout=5)  # holding at the measured position
            delays_ms = []
            rng = np.random.default_rng(3)
            for k in range(5):
                await asyncio.sleep(rng.uniform(0.05, 0.25))  # at any phase of the period
                source = time.time_ns()
                cmd_pub.put(
                    JointCommand(
                        header=cmd_pub.header(source, "joints", source_stamp_ns=source),
                        status="ok",
                        position_rad=tuple(Q0 + 0.001 * (k + 1)),
                    )
                )
                message = await servo.get(timeout=2)
                while message.header.source_stamp_ns != source:
                    message = await servo.get(timeout=2)
                delays_ms.append((message.header.sent_ns - source) / 1e6)
            arm.cancel()
            assert max(delays_ms) < 25.0, delays_ms

    asyncio.run(main())


def test_the_driver_holds_a_set_point_at_the_joint_limits():
    """services/robot_driver/node.py's last step before a set-point goes out: a command at
    wrist 3's -2 pi, extrapolated by its own velocity, reached -6.285 rad, failed the
    ServoCommand schema and ended the driver. The joint is held at its limit, its velocity
    zeroed, and the follower and smoother are held with it (the method on a stand-in driver; the
    whole process is tested above)."""
    from types import SimpleNamespace

    from tmsbot.robot import get_model
    from tmsbot.services.robot_driver.interpolate import CommandSmoother, Follower
    from tmsbot.services.robot_driver.node import RobotDriverService

    driver = SimpleNamespace(
        joint_limits=get_model("ur5").joint_limits_rad.copy(),
        follower=Follower(np.full(6, 3.0), np.full(6, 20.0), 0.008),
        smoother=CommandSmoother(0.03, 0.008),
    )
    driver.smoother.reset(np.zeros(6))
    q = np.array([0.1, -1.0, 1.0, 0.0, 1.0, -6.285])
    qd = np.array([0.1, 0.0, 0.0, 0.0, 0.0, -0.5])
    q_out, qd_out = RobotDriverService._within_limits(driver, q, qd)
    assert q_out[5] == pytest.approx(-2.0 * np.pi) and qd_out[5] == 0.0
    np.testing.assert_array_equal(q_out[:5], q[:5])
    assert qd_out[0] == 0.1
    np.testing.assert_array_equal(driver.follower.q, q_out)
    np.testing.assert_array_equal(driver.smoother.q, q_out)
    inside = np.zeros(6)
    assert RobotDriverService._within_limits(driver, inside, inside)[0] is inside
