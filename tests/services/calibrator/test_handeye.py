"""Tests for services/calibrator/handeye/ (the package's names: checks, qr24, residuals, solve)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.schemas.geometry import invert, look_at, make_transform
from tmsbot.services.calibrator import handeye as he
from tmsbot.services.calibrator import pose_schemes as ps
from tmsbot.services.calibrator.handeye.residuals import residuals_and_jacobian


def _geometry():
    Y = look_at(np.array([1.0, 0.35, 0.75]), np.array([0.45, 0.0, 0.35]))
    # the start flange's z points at the camera (the board faces it), x level
    T0 = look_at(np.array([0.45, 0.0, 0.35]), Y[:3, 3], up=(0.0, 0.0, -1.0))
    X = make_transform(
        Rotation.from_euler("z", 20, degrees=True).as_matrix(), np.array([-0.08, 0.09, 0.02])
    )
    return Y, T0, X


def _data(n, rng, noise_mm=0.0, noise_deg=0.0, scheme="spread"):
    Y, T0, X = _geometry()
    if scheme == "spread":
        M = ps.spread_scheme(T0, Y, n, rng, board_center_flange_m=[0, 0, 0.02])
    else:
        M = ps.seed_scheme(T0, n, rng)
    N = invert(Y)[None] @ M @ X[None]
    D = np.tile(np.eye(4), (n, 1, 1))
    D[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(noise_deg), (n, 3))).as_matrix()
    D[:, :3, 3] = rng.normal(0, noise_mm / 1000.0, (n, 3))
    return M, N @ D, X, Y


def _err(T_est, T_true):
    mm = 1000 * np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])
    deg = np.degrees(
        np.linalg.norm(Rotation.from_matrix(T_true[:3, :3].T @ T_est[:3, :3]).as_rotvec())
    )
    return mm, deg


def test_qr24_exact_without_noise():
    M, N, X, Y = _data(20, np.random.default_rng(0))
    for refit in (False, True):
        Xe, Ye = he.qr24(M, N, refit_translation=refit)
        np.testing.assert_allclose(Xe, X, atol=1e-9)
        np.testing.assert_allclose(Ye, Y, atol=1e-9)


def test_qr24_narrow_scheme_exact_without_noise():
    M, N, X, Y = _data(12, np.random.default_rng(1), scheme="seed")
    Xe, Ye = he.qr24(M, N)
    np.testing.assert_allclose(Ye, Y, atol=1e-9)
    np.testing.assert_allclose(Xe, X, atol=1e-9)


def test_calibrate_exact_without_noise():
    M, N, X, Y = _data(30, np.random.default_rng(2))
    res = he.calibrate(M, N)
    np.testing.assert_allclose(res.X, X, atol=1e-9)
    np.testing.assert_allclose(res.Y, Y, atol=1e-9)
    assert res.fit_rms_mm < 1e-6 and res.heldout_rms_mm < 1e-6
    assert res.rss < 1e-12
    # fitted on every pose; every pose held out once (5 folds)
    assert res.inlier.all() and res.folds == 5
    assert np.isfinite(res.heldout_err_mm).all() and res.heldout_err_mm.shape == (30,)


def test_calibrate_error_grows_with_noise():
    errs = []
    for noise in (0.1, 1.0):
        e = [
            _err(
                he.calibrate(*_data(40, np.random.default_rng(s), noise, 0.3 * noise)[:2]).Y,
                _geometry()[0],
            )[0]
            for s in range(5)
        ]
        errs.append(np.mean(e))
    # errors scale with the noise: a 10x noise gives a 4x-25x error
    assert 4 * errs[0] < errs[1] < 25 * errs[0]
    assert errs[1] < 3.0


def test_calibrate_reports_residuals_near_noise():
    M, N, X, Y = _data(60, np.random.default_rng(3), 1.0, 0.3)
    res = he.calibrate(M, N)
    # per-pose translation residual ~ sqrt(3) mm plus rotation lever arm; rotation ~ 0.52 deg
    assert 1.0 < res.heldout_rms_mm < 4.0
    assert 0.3 < res.heldout_rms_deg < 0.8
    # held out poses fit worse than the ones fitted
    assert res.heldout_rms_mm > res.fit_rms_mm and res.heldout_rms_deg > res.fit_rms_deg
    # the noise found: 1 mm and 0.3 deg per axis, isotropic
    sig = np.sqrt(np.diag(res.noise_cov))
    np.testing.assert_allclose(sig[:3], 1.0, rtol=0.3)
    np.testing.assert_allclose(np.degrees(sig[3:]), 0.3, rtol=0.3)
    assert res.noise_family == "isotropic"
    assert res.sigma_X.shape == (6,) and res.sigma_Y.shape == (6,)
    assert res.spread.rotation_spread_deg > 20


def test_predicted_sigma_covers_true_error():
    """Per component: |error| <= 3 predicted sigma for all 12 components in >= 18 of 20 seeds."""
    covered = 0
    z_all = []
    for s in range(20):
        M, N, X, Y = _data(40, np.random.default_rng(100 + s), 1.0, 0.3)
        res = he.calibrate(M, N, folds=0)
        eX = np.concatenate(
            [
                1000 * (res.X[:3, 3] - X[:3, 3]),
                np.degrees(Rotation.from_matrix(X[:3, :3].T @ res.X[:3, :3]).as_rotvec()),
            ]
        )
        eY = np.concatenate(
            [
                1000 * (res.Y[:3, 3] - Y[:3, 3]),
                np.degrees(Rotation.from_matrix(Y[:3, :3].T @ res.Y[:3, :3]).as_rotvec()),
            ]
        )
        z = np.abs(np.concatenate([eX, eY])) / np.concatenate([res.sigma_X, res.sigma_Y])
        z_all.append(z)
        covered += bool(np.all(z <= 3.0))
    assert covered >= 18
    # and the sigmas are not wildly pessimistic: RMS z-score near 1
    assert 0.6 < np.sqrt(np.mean(np.square(z_all))) < 1.5


def test_warn_narrow():
    M, N, _, _ = _data(60, np.random.default_rng(4), 1.0, 0.3, scheme="seed")
    msg = he.warn_narrow(he.calibrate(M, N), wanted_mm=1.0, wanted_deg=0.05)
    assert msg is not None and "too narrow" in msg and "rotation spread" in msg
    M, N, _, _ = _data(60, np.random.default_rng(4), 1.0, 0.3)
    assert he.warn_narrow(he.calibrate(M, N), wanted_mm=10.0, wanted_deg=1.0) is None


def test_opencv_mapping_exact_without_noise():
    M, N, X, Y = _data(20, np.random.default_rng(5))
    for method in ("SHAH", "LI"):
        Xe, Ye = he.opencv_robot_world(M, N, method)
        mm, deg = _err(Ye, Y)
        assert mm < 1e-3 and deg < 1e-4, method
        mm, deg = _err(Xe, X)
        assert mm < 1e-3 and deg < 1e-4, method


def test_pose_spread_zero_for_one_axis():
    rng = np.random.default_rng(6)
    _, T0, _ = _geometry()
    ang = rng.uniform(-0.5, 0.5, 10)
    M = np.stack(
        [
            T0 @ make_transform(Rotation.from_rotvec([0, a, 0]).as_matrix(), [a, 0, 0.1 * a])
            for a in ang
        ]
    )
    sp = he.pose_spread(M)
    assert sp.axis_spread_deg < 1e-6
    assert sp.rotation_spread_deg > 5


# --- rejections ------------------------------------------------------------------------------


@pytest.fixture
def good():
    M, N, _, _ = _data(20, np.random.default_rng(7), 1.0, 0.3)
    return M, N


def test_rejects_too_few_poses(good):
    M, N = good
    with pytest.raises(ValueError, match="at least 3 poses, got 2"):
        he.calibrate(M[:2], N[:2])
    with pytest.raises(ValueError, match="at least 3 poses, got 2"):
        he.qr24(M[:2], N[:2])


def test_rejects_negative_folds(good):
    M, N = good
    with pytest.raises(ValueError, match="folds must be >= 0"):
        he.calibrate(M, N, folds=-1)


def test_rejects_single_axis():
    _, T0, X = _geometry()
    Y = _geometry()[0]
    ang = np.linspace(-0.5, 0.5, 12)
    M = np.stack(
        [
            T0 @ make_transform(Rotation.from_rotvec([0, 0, a]).as_matrix(), [0.1 * a, a, 0])
            for a in ang
        ]
    )
    N = invert(Y)[None] @ M @ X[None]
    with pytest.raises(ValueError, match="all about one axis"):
        he.calibrate(M, N)
    with pytest.raises(ValueError, match="rank deficient"):
        he.qr24(M, N)


def test_rejects_non_rigid(good):
    M, N = good
    M = M.copy()
    M[3, :3, :3] *= 1.01
    with pytest.raises(ValueError, match=r"M \(T_base_flange\) is not rigid at poses \[3\]"):
        he.calibrate(M, N)
    N = N.copy()
    N[1, 3, 0] = 0.5
    with pytest.raises(ValueError, match=r"N \(T_cam_marker\) is not rigid"):
        he.qr24(good[0], N)
    R_ref = good[0].copy()
    R_ref[0, :3, :3] = -R_ref[0, :3, :3]  # det -1
    with pytest.raises(ValueError, match="det"):
        he.calibrate(R_ref, good[1])


def test_rejects_nan(good):
    M, N = good
    N = N.copy()
    N[5, 0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        he.calibrate(M, N)


def test_rejects_shapes(good):
    M, N = good
    with pytest.raises(ValueError, match="same shape"):
        he.calibrate(M, N[:-1])
    with pytest.raises(ValueError, match=r"must be \(n, 4, 4\), got \(20, 3, 4\)"):
        he.calibrate(M[:, :3, :], N)


def test_rejects_mispaired(good):
    M, N = good
    perm = np.random.default_rng(8).permutation(len(N))
    with pytest.raises(ValueError, match="inconsistent"):
        he.calibrate(M, N[perm])


# --- real inputs, direction, outliers, noise model ---------------------------------------------


def test_near_rigid_input_is_projected_and_reported(good):
    M, N = good
    Mr = np.round(M, 4)  # four printed digits: |R^T R - I| ~ 1e-4
    res = he.calibrate(Mr, N, folds=0)
    assert 1e-6 < res.max_rigidity_deviation < 1e-3
    ref = he.calibrate(M, N, folds=0)
    assert np.linalg.norm(res.Y[:3, 3] - ref.Y[:3, 3]) < 1e-3
    projected, dev = he.project_near_rigid(Mr, "M")
    np.testing.assert_allclose(
        np.swapaxes(projected[:, :3, :3], 1, 2) @ projected[:, :3, :3],
        np.tile(np.eye(3), (20, 1, 1)),
        atol=1e-12,
    )
    assert dev == pytest.approx(res.max_rigidity_deviation)


def test_clearly_non_rigid_is_still_refused(good):
    M, N = good
    M = M.copy()
    M[2, :3, :3] *= 1.002  # a scale, not rounding
    with pytest.raises(
        ValueError, match=r"M \(T_base_flange\) is not rigid at poses \[2\].*projected"
    ):
        he.calibrate(M, N)


@pytest.mark.parametrize("which", ["M", "N"])
def test_a_stack_in_the_other_direction_is_detected(which):
    M, N, _, _ = _data(30, np.random.default_rng(11), 1.0, 0.3)
    if which == "M":
        M = invert(M)
    else:
        N = invert(N)
    # the angles of relative motions survive inversion, their axes do not
    assert np.median(he.screw_mismatch(M, N)) < 3.0
    assert np.median(he.rotation_axis_mismatch(M, N)) > 10.0
    with pytest.raises(ValueError, match="other direction"):
        he.calibrate(M, N)


def test_axis_check_passes_consistent_data():
    M, N, _, _ = _data(30, np.random.default_rng(12), 1.0, 0.3, scheme="seed")
    assert np.median(he.rotation_axis_mismatch(M, N)) < 1.5


def test_outlier_poses_are_left_out():
    M, N, X, Y = _data(60, np.random.default_rng(13), 1.0, 0.3)
    N_clean = N
    bad = np.array([0, 17, 41])
    N = N.copy()
    D = make_transform(Rotation.from_rotvec([0.05, -0.04, 0.03]).as_matrix(), [0.015, -0.01, 0.02])
    N[bad] = N[bad] @ D
    res = he.calibrate(N=N, M=M, folds=0)
    # every gross outlier found; at most one sound pose lost beside them (chi-square 0.999 on an
    # estimated covariance)
    assert set(bad) <= set(np.nonzero(~res.inlier)[0]) and res.n_outliers <= len(bad) + 1
    # the outliers have no say: the same answer as the clean data on the poses kept
    kept = he.calibrate(M[res.inlier], N_clean[res.inlier], folds=0)
    np.testing.assert_allclose(res.Y, kept.Y, atol=1e-5)  # 10 um; the outliers are 15 mm


def _camera_noise(N, rng, mm, deg):
    out = N.copy()
    out[:, :3, 3] += rng.normal(0, 1, (len(N), 3)) * np.asarray(mm) / 1000
    w = rng.normal(0, 1, (len(N), 3)) * np.radians(deg)
    out[:, :3, :3] = Rotation.from_rotvec(w).as_matrix() @ N[:, :3, :3]
    return out


def test_anisotropic_camera_noise_is_found_and_weighed():
    mm, deg = (0.3, 0.3, 2.0), (0.4, 0.4, 0.05)
    ours, shah = [], []
    for s in range(4):
        rng = np.random.default_rng(20 + s)
        M, N, X, Y = _data(60, rng)
        N = _camera_noise(N, rng, mm, deg)
        res = he.calibrate(M, N, folds=0)
        assert res.noise_family in ("diagonal", "blocks", "full")
        sig = np.sqrt(np.diag(res.noise_cov))
        np.testing.assert_allclose(sig[:3], mm, rtol=0.35)
        np.testing.assert_allclose(np.degrees(sig[3:]), deg, rtol=0.35)
        ours.append(_err(res.Y, Y))
        shah.append(_err(he.opencv_robot_world(M, N, "SHAH")[1], Y))
    assert np.all(np.mean(ours, axis=0) < 0.8 * np.mean(shah, axis=0))


def test_given_covariance_shape_is_used_and_its_scale_fitted():
    mm, deg = np.array([0.3, 0.3, 2.0]), np.array([0.4, 0.4, 0.05])
    rng = np.random.default_rng(30)
    M, N, _, Y = _data(60, rng)
    N = _camera_noise(N, rng, mm, deg)
    C = np.diag(np.concatenate([mm, np.radians(deg)]) ** 2)
    res = he.calibrate(M, N, N_cov=4.0 * C, folds=0)  # reported sigmas twice the real ones
    assert res.noise_family == "given"
    assert res.noise_scale == pytest.approx(0.5, rel=0.2)
    np.testing.assert_allclose(np.sqrt(np.diag(res.noise_cov)), np.sqrt(np.diag(C)), rtol=0.2)
    with pytest.raises(ValueError, match="positive definite"):
        he.calibrate(M, N, N_cov=-C)
    with pytest.raises(ValueError, match=r"N_cov must be \(6, 6\) or \(60, 6, 6\)"):
        he.calibrate(M, N, N_cov=np.eye(5))


def test_analytic_jacobian_matches_finite_differences():
    rng = np.random.default_rng(31)
    M, N, X, Y = _data(15, rng, 1.0, 0.3)
    p = rng.normal(0, 1, 12) * np.array([1, 1, 1, 0.01, 0.01, 0.01] * 2)
    _, J = residuals_and_jacobian(p, M, N, X, Y)
    Jn = np.empty_like(J)
    for k in range(12):
        d = np.zeros(12)
        d[k] = 1e-6
        Jn[:, :, k] = (
            residuals_and_jacobian(p + d, M, N, X, Y)[0]
            - residuals_and_jacobian(p - d, M, N, X, Y)[0]
        ) / 2e-6
    np.testing.assert_allclose(J, Jn, atol=1e-5 * np.abs(J).max())


def test_opencv_hand_eye_methods_exact_without_noise():
    M, N, X, Y = _data(20, np.random.default_rng(32))
    for method in ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS"):
        Xe, Ye = he.opencv_hand_eye(M, N, method)
        assert _err(Ye, Y)[0] < 1e-3 and _err(Ye, Y)[1] < 1e-4, method
        assert _err(Xe, X)[0] < 1e-3 and _err(Xe, X)[1] < 1e-4, method
