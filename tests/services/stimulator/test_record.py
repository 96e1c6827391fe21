"""Tests of services/stimulator/record.py: navigator error terms and pose interpolation."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from tmsbot.schemas.geometry import make_transform
from tmsbot.services.stimulator.record import interpolate_pose, navigator_error


def test_error_terms_separate_offset_tilt_and_twist():
    rng = np.random.default_rng(3)
    T_t = make_transform(Rotation.from_rotvec(rng.normal(size=3)).as_matrix(), [0.01, 0.02, 0.1])
    # 2 mm along the target's own axis, 1 mm sideways, 3 deg tilt about x, then 5 deg twist.
    R = Rotation.from_rotvec([np.radians(3), 0, 0]) * Rotation.from_rotvec([0, 0, np.radians(5)])
    T_c = T_t @ make_transform(R.as_matrix(), [0.001, 0.0, -0.002])
    e = navigator_error(T_c, T_t)
    np.testing.assert_allclose(e.distance_mm, np.sqrt(5), atol=1e-9)
    np.testing.assert_allclose(e.angular_error_deg, 3.0, atol=1e-9)
    np.testing.assert_allclose(e.twist_error_deg, 5.0, atol=1e-6)
    # The target's centre seen from the coil's tilted axis.
    d_c = np.linalg.inv(T_c) @ np.r_[T_t[:3, 3], 1.0]
    np.testing.assert_allclose(e.target_error_mm, np.hypot(*d_c[:2]) * 1e3, atol=1e-9)
    zero = navigator_error(T_t, T_t)
    assert zero.distance_mm == 0 and zero.rotation_deg == pytest.approx(0, abs=1e-6)


def test_interpolation_matches_slerp_and_never_extrapolates():
    rng = np.random.default_rng(7)
    rots = Rotation.from_rotvec(rng.normal(scale=0.3, size=(3, 3)))
    stamps = np.array([0, 8_000_000, 16_000_000])
    T = np.stack([make_transform(r.as_matrix(), rng.normal(size=3) * 0.1) for r in rots])
    T_at, gap = interpolate_pose(stamps, T, 10_000_000)
    assert gap == 0
    np.testing.assert_allclose(T_at[:3, 3], 0.75 * T[1, :3, 3] + 0.25 * T[2, :3, 3], atol=1e-12)
    ref = Slerp(stamps, rots)([10_000_000]).as_matrix()[0]
    np.testing.assert_allclose(T_at[:3, :3], ref, atol=1e-9)
    T_late, gap = interpolate_pose(stamps, T, 20_000_000)
    assert gap == 4_000_000 and np.array_equal(T_late, T[2])
    with pytest.raises(ValueError, match=r"T \(n, 4, 4\)"):
        interpolate_pose(stamps, T[:2], 0)
