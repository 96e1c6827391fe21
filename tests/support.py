"""Helpers for tests: free loopback ports, the tmsbot command, processes that are always reaped."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tmsbot.services.ports import free_port  # noqa: F401 - the tests import it from here

REPO = Path(__file__).resolve().parents[1]


def tmsbot_command() -> list[str]:
    """The tmsbot CLI of this interpreter (works without the console script on PATH)."""
    return [sys.executable, "-m", "tmsbot.services.cli"]


class Processes:
    """Starts processes in their own process group and kills every one of them at teardown."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, args: list[str], **kwargs) -> subprocess.Popen:
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.STDOUT)
        env = dict(os.environ, PYTHONUNBUFFERED="1", **kwargs.pop("env", {}))
        proc = subprocess.Popen(args, start_new_session=True, env=env, **kwargs)
        self.procs.append(proc)
        return proc

    def tmsbot(self, *args: str, **kwargs) -> subprocess.Popen:
        return self.start([*tmsbot_command(), *args], **kwargs)

    def reap(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=5)


async def connected(sub, pub, make, timeout_s: float = 5.0):
    """Publish ``make()`` until the subscription ``sub`` gets one message (returned): sessions
    need a moment to meet before a put reaches a subscriber."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.put(make())
        try:
            return await sub.get(timeout=0.2)
        except TimeoutError:
            continue
    raise AssertionError("sessions never met")


def wait_until(predicate, timeout_s: float, period_s: float = 0.05) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` passes; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())


def listen_bus(port: int):
    """Bus settings of the session that listens (multicast off, loopback only)."""
    from tmsbot.services.bus import BusSettings

    return BusSettings(connect=[], listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)


def connect_bus(port: int):
    """Bus settings of a session that connects to :func:`listen_bus`."""
    from tmsbot.services.bus import BusSettings

    return BusSettings(connect=[f"tcp/127.0.0.1:{port}"], listen=[], multicast_scouting=False)


class SimCalibrationRig:
    """The calibration procedure's Rig on an in-process ``SimWorld`` (no stack): IK by
    ``kinematics.nearest``, joint targets fed in steps small enough for the simulated
    controller's jump check (as a driver would interpolate them), stepped until settled.
    ``hide_board`` hides the calibration board from the camera; ``moves`` counts the moves."""

    def __init__(self, world, hide_board: bool = False) -> None:
        self.world = world
        self.moves = 0
        if hide_board:
            world.renderer.set_visible("board", False)

    async def move_flange(self, T_base_flange):
        """Move the flange to ``T_base_flange`` (4, 4) m; False when unreachable or stopped."""
        import numpy as np

        from tmsbot.services.ik_solver import kinematics

        robot = self.world.robot
        q_goal = kinematics.nearest(T_base_flange, robot.q(), "ur5")
        if q_goal is None or abs(np.sin(q_goal[4])) < 0.02:
            return False
        self.moves += 1
        for _ in range(2000):
            q = robot.q()
            if np.abs(q_goal - q).max() < 1e-9 and np.abs(robot.qd()).max() < 1e-9:
                return True
            robot.command(q + np.clip(q_goal - q, -0.4, 0.4), stamp_ns=0)
            self.world.step(self.world.t_s + 0.04)
            if robot.protective_stop is not None:
                return False
        return False

    async def current_flange(self):
        """T_base_flange (4, 4) m of the arm as it stands."""
        from tmsbot.services.ik_solver import kinematics

        return kinematics.forward(self.world.robot.q(), "ur5")

    async def grab(self, n_frames: int):
        """(IR (n, H, W), depth mm (n, H, W)) of ``n_frames`` rendered frames."""
        import numpy as np

        frames = [self.world.render(with_truth=False) for _ in range(n_frames)]
        return np.stack([f.ir for f in frames]), np.stack([f.depth_mm for f in frames])

    def intrinsics(self):
        """The camera matrix K (3, 3) px."""
        return self.world.renderer.intrinsics.matrix()
