"""Helpers of the robot model's tests (tests/robot): an independent DH forward, pose errors,
the round-trip check and a generic pose."""

import math

import numpy as np

from tmsbot import robot as kin

PI = math.pi
UR5 = dict(d1=0.089159, a2=-0.425, a3=-0.39225, d4=0.10915, d5=0.09465, d6=0.0823)
POS_TOL_M = 1e-9
ROT_TOL = 1e-9  # max |R_a - R_b| element-wise, ~ the rotation angle (rad) between them
GENERIC_Q = np.array([0.9, -1.68, -1.53, 1.65, -1.4, -0.6])  # flange down, in front of the base


def dh_product(q, model, n=6):
    """Independent forward: the textbook product of the first ``n`` standard DH matrices (all
    six: the flange; 0: the base frame)."""
    m = kin.MODELS[model]
    T = np.eye(4)
    for th, d, a, al in list(zip(q, m.d, m.a, m.alpha, strict=True))[:n]:
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        T = T @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return T


def pose_errors(Ta, Tb):
    """(position error m, rotation error) of stacked transforms, worst case."""
    pos = np.abs(Ta[..., :3, 3] - Tb[..., :3, 3]).max()
    rot = np.abs(Ta[..., :3, :3] - Tb[..., :3, :3]).max()
    return pos, rot


def assert_maps_back(Q, T, model="ur5", T_flange_tool=None):
    assert Q.ndim == 2 and Q.shape[1] == 6
    for q in Q:
        pos, rot = pose_errors(kin.forward(q, model, T_flange_tool), T)
        assert pos < POS_TOL_M and rot < ROT_TOL, (q, pos, rot)
        assert np.all(q > -PI) and np.all(q <= PI)
