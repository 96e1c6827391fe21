"""Tests of services/calibrator/collection.py: one pose's steps (arrive, grab, detect, order,
check, keep) against a rig that needs no renderer, the detect step replaced by a fixed fit."""

import asyncio

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.services.calibrator import board as bd
from tmsbot.services.calibrator import detection
from tmsbot.services.calibrator.collection import CalibrationError, PoseCollection
from tmsbot.services.calibrator.config import CalibratorSettings
from tmsbot.services.calibrator.orderings import board_symmetries

BOARD = bd.Checkerboard(7, 5, 0.03)
UV = np.arange(70.0).reshape(35, 2)  # distinct corners: a reordering shows
DEPTH_M = np.linspace(0.6, 0.7, 35)


def facing(turn_deg: float = 0.0) -> np.ndarray:
    """T_cam_marker 0.65 m in front of the printed face, turned about the marker's z."""
    T = np.eye(4)
    T[:3, :3] = (
        np.diag([1.0, -1.0, -1.0]) @ Rotation.from_euler("z", turn_deg, degrees=True).as_matrix()
    )
    T[:3, 3] = (0.0, 0.0, 0.65)
    return T


class Rig:
    """Arrives where asked (unless told not to) and returns blank frames."""

    def __init__(self, reachable=True) -> None:
        self.T, self.reachable, self.grabs = np.eye(4), reachable, 0

    async def move_flange(self, T):
        self.T = np.asarray(T)
        return self.reachable

    async def current_flange(self):
        return self.T

    async def grab(self, n_frames):
        self.grabs += 1
        return np.zeros((n_frames, 424, 512)), np.zeros((n_frames, 424, 512), np.uint16)

    def intrinsics(self):
        return np.array([[365.0, 0, 255.5], [0, 365.0, 211.5], [0, 0, 1]])


def fits(monkeypatch, *T_cam_marker):
    """The detect step returns these marker poses in turn."""
    poses = iter(T_cam_marker)

    def fake(ir, depth, K, board, settings):
        return detection.Seen(UV, DEPTH_M, bd.MarkerPose(next(poses), 0.001, 0.2, 35, "fused"))

    monkeypatch.setattr(detection, "analyse_frames", fake)


def measure_all(poses, goals):
    async def run():
        return [await poses.measure(T, first=(i == 0)) for i, T in enumerate(goals)]

    return asyncio.run(run())


def test_a_kept_pose_is_stored_in_the_start_ordering(monkeypatch):
    fits(monkeypatch, facing(), facing())
    poses = PoseCollection(Rig(), CalibratorSettings(), BOARD)
    start, second = measure_all(poses, [np.eye(4), np.eye(4)])
    assert (start.status, second.status) == ("ok", "ok") and second.pair_index == 1
    k = [name for name, _, _ in board_symmetries(BOARD)].index(start.ordering)
    _, perm, S = board_symmetries(BOARD)[k]
    assert second.ordering == start.ordering and second.guess_error_deg == pytest.approx(
        0, abs=1e-6
    )
    np.testing.assert_allclose(poses.N[1], facing() @ S, atol=1e-12)
    np.testing.assert_array_equal(poses.observations[1].uv, UV[perm])
    assert poses.image_size == (512, 424) and poses.N_cov == [None, None]


def test_a_marker_turned_past_the_guess_limit_is_inconsistent(monkeypatch):
    fits(monkeypatch, facing(), facing(30.0))
    poses = PoseCollection(Rig(), CalibratorSettings(max_guess_error_deg=20.0), BOARD)
    _, turned = measure_all(poses, [np.eye(4), np.eye(4)])
    assert turned.status == "inconsistent" and turned.pair_index == -1
    np.testing.assert_allclose(turned.guess_error_deg, 30.0, atol=1e-9)
    assert "marker rotation 30.0 deg" in turned.reason and len(poses.M) == 1


def test_an_unreachable_start_pose_fails_before_grabbing():
    rig = Rig(reachable=False)
    poses = PoseCollection(rig, CalibratorSettings(), BOARD)
    with pytest.raises(CalibrationError, match="start pose failed: unreachable") as error:
        asyncio.run(poses.collect_start(np.eye(4)))
    assert [d.status for d in error.value.diagnostics] == ["unreachable"] and rig.grabs == 0
