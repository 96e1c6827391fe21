"""A hand-eye calibration for the fault suite, made in-process on a SimWorld (no stack needed)."""

from __future__ import annotations

import asyncio
from pathlib import Path

from tmsbot.services.calibrator.config import CalibratorSettings
from tmsbot.services.calibrator.node import run_and_save

from support import SimCalibrationRig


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
        asyncio.run(
            run_and_save(SimCalibrationRig(world), settings, seed, intrinsics=False, version=1)
        )
    return path
