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


def target(pub, z: float = 0.1):
    """A valid Target from ``pub`` (its next header, stamped now): the coil ``z`` m from the
    head along its z (the bus tests' message)."""
    from tmsbot.schemas import Pose, Target

    return Target(
        header=pub.header(stamp_ns=time.time_ns(), frame_id="head"),
        T_head_coil=Pose(position_m=(0, 0, z), orientation_xyzw=(0, 0, 0, 1)),
    )


def refused(bus, sub, kind: str) -> int:
    """How many messages of ``sub``'s key ``bus`` refused as ``kind`` (``"stale"``, ...)."""
    return bus.counters.snapshot()["refused"].get(sub.key_expr, {}).get(kind, 0)


class SimCalibrationRig:
    """The calibration procedure's Rig on an in-process ``SimWorld`` (no stack): IK by
    ``tmsbot.robot.nearest``, joint targets fed in steps small enough for the simulated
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

        from tmsbot.robot import nearest

        robot = self.world.robot
        q_goal = nearest(T_base_flange, robot.q(), "ur5")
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
        from tmsbot.robot import forward

        return forward(self.world.robot.q(), "ur5")

    async def grab(self, n_frames: int):
        """(IR (n, H, W), depth mm (n, H, W)) of ``n_frames`` rendered frames."""
        import numpy as np

        frames = [self.world.render(with_truth=False) for _ in range(n_frames)]
        return np.stack([f.ir for f in frames]), np.stack([f.depth_mm for f in frames])

    def intrinsics(self):
        """The camera matrix K (3, 3) px."""
        return self.world.renderer.intrinsics.matrix()


def endpoints(port: int) -> list[str]:
    """``tmsbot run`` flags: connect to the test's bus on ``port``, listen on any port."""
    return ["-e", f"tcp/127.0.0.1:{port}", "-l", "tcp/127.0.0.1:0"]


async def ready(health) -> None:
    """Wait for a service's second heartbeat: by then its subscriptions have reached us."""
    await health.get(timeout=20)
    await health.get(timeout=5)


async def beat_where(sub, predicate, timeout: float = 10.0):
    """The first heartbeat for which ``predicate(beat)`` holds (TimeoutError otherwise)."""
    import asyncio

    async with asyncio.timeout(timeout):
        while True:
            beat = await sub.get()
            if predicate(beat):
                return beat


def synthetic_pairs(n: int = 20, seed: int = 0, noise_mm: float = 0.3, noise_deg: float = 0.05):
    """Hand-eye pose pairs ``M_i X = Y N_i`` with spread rotations and a little marker noise.

    Returns ``(M (n, 4, 4), N (n, 4, 4), X (4, 4), Y (4, 4))``, metres.
    """
    import numpy as np
    from scipy.spatial.transform import Rotation

    from tmsbot.schemas.geometry import invert, make_transform

    rng = np.random.default_rng(seed)
    X = make_transform(Rotation.from_rotvec([0.1, -0.2, 1.5]).as_matrix(), [0.0, -0.06, 0.02])
    Y = make_transform(Rotation.from_rotvec([2.0, 0.3, -0.4]).as_matrix(), [0.3, 1.0, 0.7])
    M = np.empty((n, 4, 4))
    N = np.empty((n, 4, 4))
    for i in range(n):
        M[i] = make_transform(
            Rotation.from_rotvec(rng.uniform(-0.7, 0.7, 3)).as_matrix(),
            rng.uniform([0.3, 0.3, 0.3], [0.5, 0.5, 0.5]),
        )
        E = make_transform(
            Rotation.from_rotvec(rng.normal(0, np.radians(noise_deg), 3)).as_matrix(),
            rng.normal(0, noise_mm / 1000, 3),
        )
        N[i] = invert(Y) @ M[i] @ X @ E
    return M, N, X, Y


def fixed_calibration(T_base_cam, header=None):
    """A CalibrationResult holding ``T_base_cam`` (4, 4) exactly, with zero residuals: the
    calibration a test or bench gives a service (``header`` defaults to stamp 1, seq 0)."""
    import numpy as np

    from tmsbot.schemas import CalibrationResult, Header, Pose, ResidualStats

    stats = ResidualStats(n=1, rms_mm=0, max_mm=0, rms_deg=0, max_deg=0)
    return CalibrationResult(
        header=header or Header(stamp_ns=1, seq=0, frame_id="base"),
        created_iso="2026-01-01T00:00:00",
        robot_id="sim",
        camera_id="sim",
        T_base_cam=Pose.from_matrix(np.asarray(T_base_cam, dtype=float)),
        T_flange_marker=Pose.from_matrix(np.eye(4)),
        sigma_T_base_cam=(0,) * 6,
        sigma_T_flange_marker=(0,) * 6,
        train=stats,
        test=stats,
        rss=0.0,
        n_poses=1,
    )


def random_T(rng, scale_m: float = 1.0, scale_rad: float | None = None):
    """A random rigid transform (4, 4) from ``rng`` (a seeded ``np.random.Generator``).

    The rotation is uniform over all rotations (a normalised Gaussian quaternion), or, with
    ``scale_rad``, a rotation vector drawn N(0, scale_rad) per axis (a small turn about a random
    axis); the translation is N(0, scale_m) per axis (m).
    """
    import numpy as np

    from tmsbot.schemas.geometry import (
        make_transform,
        rotation_from_quaternion,
        rotation_from_vector,
    )

    if scale_rad is None:
        q = rng.normal(size=4)
        R = rotation_from_quaternion(q / np.linalg.norm(q))
    else:
        R = rotation_from_vector(rng.normal(scale=scale_rad, size=3))
    return make_transform(R, rng.normal(scale=scale_m, size=3))


#: A camera facing a head: the head's x toward the camera (camera z reversed), its z up
#: (camera -y).
R_CAM_FACING = ((0.0, 1.0, 0.0), (0.0, 0.0, -1.0), (-1.0, 0.0, 0.0))


def turning_head_pose(t_s: float):
    """T_cam_head (4, 4) ``t_s`` seconds after the motion starts: 0.95 m away, 20 mm/s
    sideways, 6 deg/s about the head's z."""
    import math

    import numpy as np
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    turn = Rotation.from_rotvec([0.0, 0.0, math.radians(6.0) * t_s]).as_matrix()
    T[:3, :3] = np.asarray(R_CAM_FACING) @ turn
    T[:3, 3] = [0.02 - 0.02 * t_s, -0.03 + 0.01 * t_s, 0.95]
    return T
