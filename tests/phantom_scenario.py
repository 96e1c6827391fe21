"""A synthetic phantom session for the evaluation's tests: a head turning on a phantom UR5, a
coil robot following it a set lag behind with a set offset, both logged as joint states."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tmsbot import robot as kin
from tmsbot.schemas.geometry import invert, make_transform
from tmsbot.services.evaluation.evaluate import JointLog, RobotsCalibration


def rz(angle_rad: float) -> np.ndarray:
    return Rotation.from_rotvec([0.0, 0.0, angle_rad]).as_matrix()


#: The simulator's layout, written out (the product's tests do not import the simulator).
T_BASE_HEAD0 = make_transform(rz(np.pi / 2), [0.5, 0.0, 0.25])
T_BASE_PB = make_transform(rz(np.pi), [0.9, -0.5, -0.1])
T_FLANGE_HEAD = make_transform(rz(np.pi / 2), [0.004, -0.003, 0.16])
#: A target on the head's left side, its z into the head.
T_HEAD_TARGET = make_transform(
    Rotation.from_rotvec([np.pi / 2 + 0.4, 0.0, 0.0]).as_matrix(), [0.0, 0.085, 0.055]
)
T_FLANGE_COIL = make_transform(np.eye(3), [0.0, 0.0, 0.075])
Q_COIL0 = np.array([2.685, -1.889, 1.887, 0.443, 1.160, -0.189])


def calibration(covariance=None) -> RobotsCalibration:
    return RobotsCalibration(
        "ur5",
        "ur5",
        T_FLANGE_COIL,
        T_BASE_PB,
        T_FLANGE_HEAD,
        T_HEAD_TARGET,
        np.zeros((12, 12)) if covariance is None else covariance,
    )


def head_at(t_s: np.ndarray) -> np.ndarray:
    """Still for 4 s, then a 12 deg yaw swing (0.25 Hz) for 8 s, then still (n, 4, 4)."""
    t = np.asarray(t_s, float)
    moving = (t > 4.0) & (t < 12.0)
    angle = np.where(moving, np.radians(12.0) * np.sin(2 * np.pi * 0.25 * (t - 4.0)), 0.0)
    return np.stack([T_BASE_HEAD0 @ make_transform(rz(a), [0.0, 0.0, 0.0]) for a in angle])


def session(
    lag_s: float = 0.04, offset_mm: float = 0.5, duration_s: float = 16.0, t0_ns: int = 10**18
) -> tuple[JointLog, JointLog, tuple[int, int]]:
    """Phantom log (500 Hz) and coil log (125 Hz, its own phase): the coil ``lag_s`` behind
    the head and ``offset_mm`` off the target along the target's x."""
    t_p = np.arange(0.0, duration_s, 0.002)
    q = None
    qp = []
    for T in head_at(t_p):
        goal = invert(T_BASE_PB) @ T @ invert(T_FLANGE_HEAD)
        q = kin.inverse(goal, "ur5")[0] if q is None else kin.nearest(goal, q, "ur5")
        qp.append(q)
    t_c = np.arange(0.003, duration_s, 0.008)
    offset = make_transform(np.eye(3), [offset_mm / 1e3, 0.0, 0.0])
    qc, q = [], Q_COIL0
    for T in head_at(t_c - lag_s):
        q = kin.nearest(T @ T_HEAD_TARGET @ offset, q, "ur5", T_flange_tool=T_FLANGE_COIL)
        qc.append(q)
    phantom = JointLog(t0_ns + np.round(t_p * 1e9).astype(np.int64), np.asarray(qp))
    coil = JointLog(t0_ns + np.round(t_c * 1e9).astype(np.int64), np.asarray(qc))
    return phantom, coil, (t0_ns + int(1e9), t0_ns + int((duration_s - 1) * 1e9))
