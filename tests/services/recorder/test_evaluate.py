"""Tests of services/recorder/evaluate.py: head-frame offsets and tracking errors."""

import numpy as np
from scipy.spatial.transform import Rotation

from tmsbot.schemas.geometry import make_transform
from tmsbot.services.recorder.evaluate import fit_head_offset, head_offset, tracking_error

from support import random_T


def test_error_of_offset_and_perturbation():
    rng = np.random.default_rng(0)
    T_true = random_T(rng, scale_rad=1.0)
    X = make_transform(np.eye(3), [0.01, 0.02, -0.03])
    np.testing.assert_allclose(tracking_error(T_true @ X, T_true, X), (0.0, 0.0), atol=1e-6)
    D = make_transform(Rotation.from_rotvec([0.0, 0.0, np.radians(0.5)]).as_matrix(), [0.001, 0, 0])
    mm, deg = tracking_error(T_true @ X @ D, T_true, X)
    np.testing.assert_allclose((mm, deg), (1.0, 0.5), atol=1e-9)
    np.testing.assert_allclose(head_offset(T_true @ X, T_true), X, atol=1e-12)


def test_first_frame_offset_carries_its_error_and_the_fit_removes_it():
    rng = np.random.default_rng(1)
    X = random_T(rng, scale_rad=0.3)
    T_true = np.stack([random_T(rng, scale_rad=1.0) for _ in range(50)])
    # A tracker whose every frame is right but for zero-mean noise, and whose first frame is
    # 2 mm off: fixing X at that frame puts 2 mm into every later error, fitting it does not.
    noise = np.stack([make_transform(np.eye(3), rng.normal(scale=1e-4, size=3)) for _ in range(50)])
    noise[0] = make_transform(np.eye(3), [0.002, 0.0, 0.0])
    T_est = T_true @ X @ noise
    first_mm, _ = tracking_error(T_est, T_true, head_offset(T_est[0], T_true[0]))
    fitted_mm, fitted_deg = tracking_error(T_est, T_true, fit_head_offset(T_est, T_true))
    assert np.median(first_mm) > 1.5
    assert np.median(fitted_mm[1:]) < 0.25  # the noise (0.1 mm an axis) and no more
    assert fitted_deg.max() < 1e-6


def test_stacks_give_arrays_and_singles_give_floats():
    rng = np.random.default_rng(2)
    T = np.stack([random_T(rng, scale_rad=1.0) for _ in range(4)])
    mm, deg = tracking_error(T, T)
    assert mm.shape == (4,) and deg.shape == (4,)
    one = tracking_error(T[0], T[1])
    assert isinstance(one[0], float) and isinstance(one[1], float)
