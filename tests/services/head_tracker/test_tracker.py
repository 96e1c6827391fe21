"""Tests for services/head_tracker/tracker.py (with reference.py and register.py end to end)."""

import time

import numpy as np
import pytest

from tmsbot.services.head_tracker.smooth import SmoothingSettings
from tmsbot.services.head_tracker.tracker import LOST, TRACKING, HeadTracker, TrackerSettings
from tmsbot.services.recorder.evaluate import head_offset, tracking_error
from tmsbot.sim.head_model import head_mesh
from tmsbot.sim.kinect import DepthRenderer, Intrinsics, KinectNoise
from tmsbot.sim.motion import make_profile

K = Intrinsics()
R_CAM_FACING = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
HOLD = 10  # still frames before the motion starts (the reference needs 8)


def sequence(profile, n, dist=1.0, hide=None, seed=1):
    """Yield (k, stamp_ns, depth_mm, T_cam_head_true) at 30 Hz; head hidden for k in hide."""
    V, F = head_mesh()
    r = DepthRenderer(K, KinectNoise(), seed=seed)
    r.add_mesh("head", V, F)
    T0 = np.eye(4)
    T0[:3, :3] = R_CAM_FACING
    T0[:3, 3] = [0.02, -0.03, dist]
    for k in range(n):
        T = T0 @ profile.pose(max(0.0, (k - HOLD) / 30.0))
        r.set_pose("head", T)
        r.set_visible("head", not (hide is not None and hide[0] <= k < hide[1]))
        yield k, k * 33_333_333, r.render(np.eye(4), with_truth=False).depth_mm, T


def run(profile, n, **kw):
    tracker = HeadTracker(K)
    X, errs, states = None, {}, []
    for k, stamp, depth, T in sequence(profile, n, **kw):
        res = tracker.update(depth, stamp)
        states.append(res.state)
        if res.state == TRACKING:
            if X is None:
                X = head_offset(res.T_cam_head, T)
            errs[k] = tracking_error(res.T_cam_head, T, X)
    return states, errs


def rms(values):
    return np.sqrt(np.mean(np.square(np.asarray(values)), axis=0))


def test_initialises_then_tracks_still_head():
    states, errs = run(make_profile("still"), 20)
    assert states[:7] == ["INITIALISING"] * 7
    assert all(s == TRACKING for s in states[7:])
    # Still head: the pose stays at the reference (well under the 0.5 mm / 0.25 deg target).
    assert rms(list(errs.values()))[0] < 0.3 and rms(list(errs.values()))[1] < 0.15


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "kw"),
    [
        ("random_smooth", {"seed": 3, "translation_m": 0.03, "rotation_rad": np.radians(20.0)}),
        ("sudden_turns", {}),
    ],
)
def test_motion_sequence_accuracy(name, kw):
    """4.7 s at 30 Hz, up to 30 mm/s and 30 deg/s: RMS <= 0.5 mm and <= 0.25 deg."""
    states, errs = run(make_profile(name, **kw), 140)
    assert all(s == TRACKING for s in states[7:]), "".join(s[0] for s in states)
    e = np.array(list(errs.values()))
    mm, deg = rms(e)
    assert mm <= 0.5 and deg <= 0.25, (mm, deg)
    assert e[:, 0].max() < 1.5 and e[:, 1].max() < 0.75


@pytest.mark.slow
def test_occlusion_lost_then_recovered_in_same_frame():
    hide = (40, 70)  # 1 s
    states, errs = run(make_profile("sudden_turns"), 110, hide=hide)
    assert states[39] == TRACKING
    assert all(s == LOST for s in states[hide[0] : hide[1]])
    recovered = next(k for k in range(hide[1], len(states)) if states[k] == TRACKING)
    assert recovered - hide[1] < 30, "recovery took more than 1 s"
    after = [errs[k] for k in range(recovered, len(states)) if k in errs]
    mm, deg = rms(after)
    assert mm <= 0.5 and deg <= 0.25, (mm, deg)  # same head frame H_track as before


def test_empty_invalid_headless_frames_give_lost():
    tracker = HeadTracker(K)
    blank = [
        np.zeros((K.height, K.width), np.uint16),
        np.full((K.height, K.width), 65535, np.uint16),
        np.full((K.height, K.width), 1000, np.uint16),
    ]
    for i, d in enumerate(blank):
        res = tracker.update(d, i)
        assert res.state == LOST and res.T_cam_head is None
    # And after tracking has started.
    for _k, stamp, depth, _T in sequence(make_profile("still"), 10):
        res = tracker.update(depth, stamp + 10**9)
    assert res.state == TRACKING
    for i, d in enumerate(blank):
        res = tracker.update(d, 2 * 10**9 + i * 33_333_333)
        assert res.state == LOST and res.T_cam_head is None
        assert res.reason in ("few points", "no head")


def test_impossible_jump_is_lost():
    tracker = HeadTracker(K)
    frames = list(sequence(make_profile("still"), 10))
    for _k, stamp, depth, _T in frames:
        res = tracker.update(depth, stamp)
    assert res.state == TRACKING
    # Shift the head 4 cm in one frame (1.2 m/s): the tracker may follow it but must flag it.
    shifted = np.zeros_like(frames[-1][2])
    shifted[:, 11:] = frames[-1][2][:, :-11]
    res = tracker.update(shifted, frames[-1][1] + 33_333_333)
    assert res.state == LOST


def test_rejects_bad_input():
    tracker = HeadTracker(K)
    with pytest.raises(ValueError, match="uint16"):
        tracker.update(np.zeros((424, 512), np.float32), 0)
    with pytest.raises(ValueError, match="2-D"):
        tracker.update(np.zeros(5, np.uint16), 0)


def test_while_tracking_excluded_points_are_dropped_from_the_crop_as_if_masked():
    """Tracking drops the points inside exclusions from the head's crop instead of blanking the
    image first: the same points, so the same pose (a coil box on the scalp, a link beside it,
    a link far away that is skipped)."""
    from tmsbot.services.head_tracker.exclusions import CapsuleExclusion, Exclusion, mask_exclusions

    tracker = HeadTracker(K)
    frames = list(sequence(make_profile("still"), HOLD + 3))
    for _, stamp, depth, _ in frames[:-1]:
        tracker.update(depth, stamp)
    assert tracker.state == TRACKING
    _, stamp, depth, _ = frames[-1]
    T_pred = tracker._predict(stamp)
    centre = T_pred[:3, 3]  # the crop's centre
    T_box = np.eye(4)
    T_box[:3, 3] = centre + [0.0, 0.0, -0.09]  # in front of the face, towards the camera
    coil = Exclusion(T_box, np.array([-0.04, -0.04, -0.03]), np.array([0.04, 0.04, 0.03]))
    beside = CapsuleExclusion(centre + [0.08, -0.1, -0.05], centre + [0.08, 0.1, -0.05], 0.04)
    far = CapsuleExclusion(centre + [0.6, 0.0, 0.0], centre + [0.9, 0.0, 0.0], 0.04)
    r = tracker.reference.radius_m + tracker.s.crop_margin_m
    assert coil.near(centre, r) and beside.near(centre, r) and not far.near(centre, r)
    exclude = (coil, beside, far)
    k = (K.fx, K.fy, K.cx, K.cy)
    by_points = tracker._cloud_near(depth, centre, r, exclude)
    by_mask = tracker._cloud_near(mask_exclusions(depth, k, exclude), centre, r)
    whole = tracker._cloud_near(depth, centre, r)
    assert 0 < by_points.shape[0] < whole.shape[0] - 200
    np.testing.assert_array_equal(by_points, by_mask)
    res = tracker.update(depth, stamp, exclude)
    # The crop's head points (segment.py: the body and background dropped) are registered.
    head = tracker._head_points(by_points, centre, T_pred)
    assert res.state == TRACKING and res.n_points == head.shape[0] > 0.9 * by_points.shape[0]


def test_prediction_does_not_extrapolate_across_a_camera_stall():
    """The last frame-to-frame step (noise, here 0.3 mm) is continued over a frame period, not
    scaled by a 3 s stall (that put registration's start 27 mm off). Without the pose filter
    (its own gap rule: tests/services/head_tracker/test_smooth.py)."""
    tracker = HeadTracker(K, TrackerSettings(smoothing=SmoothingSettings(enabled=False)))
    T0, T1 = np.eye(4), np.eye(4)
    T1[0, 3] = 0.0003
    period = 33_000_000
    tracker._prev, tracker._last = (0, T0), (period, T1)
    np.testing.assert_allclose(tracker._predict(2 * period)[:3, 3], [0.0006, 0, 0], atol=1e-12)
    np.testing.assert_array_equal(tracker._predict(period + 3_000_000_000), T1)


def test_a_failing_re_acquisition_is_paced_to_its_share_of_the_time_and_still_recovers():
    """Head-sized frames it cannot re-acquire (the head upside down: a board or an arm in
    front of it, say) for 2 s: at most ``reacquire_max_duty`` of that time goes into attempts;
    the head back, it is tracked again within 0.5 s."""
    tracker = HeadTracker(K, TrackerSettings(reacquire_max_duty=0.25))
    frames = list(sequence(make_profile("still"), 12))
    for _k, stamp, depth, _T in frames:
        res = tracker.update(depth, stamp)
    assert res.state == TRACKING
    t, period = frames[-1][1], 33_333_333
    unfindable = np.ascontiguousarray(frames[-1][2][::-1, ::-1])
    tracker.update(unfindable, t := t + period)  # the fit fails: LOST
    reasons, busy_s = [], 0.0
    for _ in range(60):
        t0 = time.perf_counter()
        res = tracker.update(unfindable, t := t + period)
        busy_s += time.perf_counter() - t0
        reasons.append(res.reason)
        assert res.state == LOST
    attempts = reasons.count("re-acquisition failed")
    assert attempts >= 2 and reasons.count("re-acquisition paced") >= attempts, reasons
    # The attempts' compute over the frames' 2 s, plus the last attempt's own share.
    assert busy_s <= 0.25 * 60 * period * 1e-9 + busy_s / attempts, (busy_s, attempts)
    for k in range(15):  # noqa: B007 - how many frames it took, asserted below
        res = tracker.update(frames[-1][2], t := t + period)
        if res.state == TRACKING:
            break
    assert res.state == TRACKING and k * period * 1e-9 < 0.5, (k, res.reason)


def test_a_converged_registration_reports_the_quality_a_fresh_pairing_gives():
    """The projective back end takes fitness and RMS from its last pairing once converged
    (the pose moved < tol_m since): the same figures as pairing again at the final pose."""
    tracker = HeadTracker(K)
    frames = list(sequence(make_profile("random_smooth", seed=2), 30))
    for _k, stamp, depth, _T in frames[:12]:
        tracker.update(depth, stamp)
    registrar = tracker._registrar
    compared = 0
    for _k, stamp, depth, _T in frames[12:]:
        T_pred = tracker._predict(stamp)
        p = tracker._cloud_near(depth, T_pred[:3, 3], tracker.reference.radius_m + 0.015)
        reg = registrar.register(p, T_pred)
        fitness, rmse = registrar._quality(p, np.linalg.inv(reg.T_cam_head))
        if reg.iterations < registrar.s.max_iterations:  # converged
            compared += 1
            assert abs(reg.fitness - fitness) <= 0.01, (reg.fitness, fitness)
            assert abs(reg.inlier_rmse_m - rmse) <= 0.02 * rmse, (reg.inlier_rmse_m, rmse)
        tracker.update(depth, stamp)
    assert compared >= 10, compared
