"""A hand-eye calibration for the fault suite, made in-process on a SimWorld (no stack needed)."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from tmsbot.services.calibrator.config import CalibratorSettings
from tmsbot.services.calibrator.node import run_and_save
from tmsbot.services.ik_solver import kinematics


class SimRig:
    """The calibration procedure's rig on a SimWorld: IK by kinematics.nearest, stepped to rest."""

    def __init__(self, world) -> None:
        self.world = world

    async def move_flange(self, T_base_flange: np.ndarray) -> bool:
        robot = self.world.robot
        q_goal = kinematics.nearest(T_base_flange, robot.q(), "ur5")
        if q_goal is None or abs(np.sin(q_goal[4])) < 0.02:
            return False
        for _ in range(2000):
            q = robot.q()
            if np.abs(q_goal - q).max() < 1e-9 and np.abs(robot.qd()).max() < 1e-9:
                return True
            robot.command(q + np.clip(q_goal - q, -0.4, 0.4), stamp_ns=0)
            self.world.step(self.world.t_s + 0.04)
            if robot.protective_stop is not None:
                return False
        return False

    async def current_flange(self) -> np.ndarray:
        return kinematics.forward(self.world.robot.q(), "ur5")

    async def grab(self, n_frames: int):
        frames = [self.world.render(with_truth=False) for _ in range(n_frames)]
        return np.stack([f.ir for f in frames]), np.stack([f.depth_mm for f in frames])

    def intrinsics(self) -> np.ndarray:
        return self.world.renderer.intrinsics.matrix()


def make_calibration(path: Path, n_poses: int = 16, seed: int = 7) -> Path:
    """Calibrate base->camera on a simulated rig and write the calibration file to ``path``."""
    from tmsbot.sim import world as sim_world

    settings = CalibratorSettings(
        n_poses=n_poses,
        frames_per_pose=1,
        max_replacements=20,
        min_poses=10,
        calibration_file=path,
        return_to_start=False,
    )
    with sim_world.SimWorld(tool="board", seed=3) as world:
        asyncio.run(run_and_save(SimRig(world), settings, seed, intrinsics=False, version=1))
    return path
