"""Tests of services/calibrator/procedure.py: collect and solve against an in-process simulator."""

import asyncio

import numpy as np
import pytest

from tmsbot.schemas.geometry import rotation_angle_rad
from tmsbot.services.calibrator import board as bd
from tmsbot.services.calibrator import detection, procedure
from tmsbot.services.calibrator.config import CalibratorSettings
from tmsbot.sim import world as sim_world

from support import SimCalibrationRig as SimRig


@pytest.fixture
def normalised_link_poses(monkeypatch):
    """Work around sim/robot.py's _pose_matrix, which does not normalise PyBullet's float32
    quaternions: some link rotations then miss the renderer's 1e-6 orthonormality check."""
    from tmsbot.sim import robot as sim_robot

    original = sim_robot._pose_matrix

    def normalised(position, quaternion_xyzw):
        q = np.asarray(quaternion_xyzw, dtype=np.float64)
        return original(position, q / np.linalg.norm(q))

    monkeypatch.setattr(sim_robot, "_pose_matrix", normalised)


@pytest.mark.slow
def test_spread_scheme_recovers_true_base_to_camera(normalised_link_poses):
    settings = CalibratorSettings(n_poses=32, frames_per_pose=2, max_replacements=30)
    with sim_world.SimWorld(tool="board", seed=3) as world:
        rig = SimRig(world)
        outcome = asyncio.run(
            procedure.collect_and_calibrate(rig, settings, np.random.default_rng(7))
        )
    Y = outcome.result.Y
    T_true = sim_world.T_BASE_CAM
    err_mm = 1000 * np.linalg.norm(Y[:3, 3] - T_true[:3, 3])
    err_deg = np.degrees(rotation_angle_rad(T_true[:3, :3].T @ Y[:3, :3]))
    print(f"base->cam error {err_mm:.3f} mm {err_deg:.4f} deg; sigma {outcome.result.sigma_Y}")
    assert err_mm < 2.0
    assert err_deg < 0.2
    assert len(outcome.M) == 32
    assert outcome.diagnostics[0].status == "ok"
    assert sum(d.status == "ok" for d in outcome.diagnostics) == 32
    # X is the board mount in board.py's marker frame: the config's guess is within a few mm.
    np.testing.assert_allclose(outcome.result.X, settings.X_guess(), atol=0.005)
    # the predicted uncertainty is honest: the true error within ~4 sigma
    sigma_mm = np.linalg.norm(outcome.result.sigma_Y[:3])
    assert err_mm < 4 * sigma_mm + 0.5


def test_board_never_visible_gives_a_clear_error():
    settings = CalibratorSettings(n_poses=12, frames_per_pose=1, max_replacements=2)
    with sim_world.SimWorld(tool="board", render_robot=False) as world:
        rig = SimRig(world, hide_board=True)
        with pytest.raises(procedure.CalibrationError, match="start pose failed.*not_found") as e:
            asyncio.run(procedure.collect_and_calibrate(rig, settings, np.random.default_rng(0)))
    assert [d.status for d in e.value.diagnostics] == ["not_found"]


class FlakyRig:
    """A rig that always arrives and returns blank frames (fast, no renderer)."""

    def __init__(self) -> None:
        self.T = np.eye(4)
        self.n = 0

    async def move_flange(self, T):
        self.T = np.asarray(T)
        return True

    async def current_flange(self):
        return self.T

    async def grab(self, n_frames):
        self.n += 1
        return np.zeros((n_frames, 424, 512), np.uint16), np.zeros((n_frames, 424, 512), np.uint16)

    def intrinsics(self):
        return np.array([[365.0, 0, 255.5], [0, 365.0, 211.5], [0, 0, 1]])


def test_too_few_good_poses_says_why(monkeypatch):
    """Only the start pose sees the board: too few poses, counted by failure kind."""
    uv = np.zeros((35, 2))
    # camera 0.65 m in front of the printed face (marker z towards the camera)
    facing = bd.MarkerPose(_T(0.0, 0.0, 0.65) @ _Rx180(), 0.001, 0.1, 35, "fused")
    calls = {"n": 0}

    def fake_analyse(ir, depth, K, board, settings):
        calls["n"] += 1
        if calls["n"] == 1:
            return detection.Seen(uv, np.full(35, 0.65), facing)
        return "not_found: no 7x5 corner grid in the IR image"

    monkeypatch.setattr(detection, "analyse_frames", fake_analyse)
    settings = CalibratorSettings(n_poses=12, max_replacements=5, min_poses=10)
    rig = FlakyRig()
    with pytest.raises(procedure.CalibrationError, match=r"too few good poses: 1 of 12") as e:
        asyncio.run(procedure.collect_and_calibrate(rig, settings, np.random.default_rng(0)))
    message = str(e.value)
    assert "not_found=" in message and "no 7x5 corner grid" in message
    statuses = [d.status for d in e.value.diagnostics]
    assert statuses[0] == "ok" and set(statuses[1:]) == {"not_found"}
    # tries are bounded: it stops once min_poses can no longer be reached
    assert len(statuses) < settings.n_poses + settings.max_replacements
    assert rig.n == len(statuses)


def _T(x, y, z):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _Rx180():
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    return T
