"""Tests of services/head_tracker/camera_motion.py: a camera that moved, seen in the still room."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.schemas.geometry import rotation_angle_rad
from tmsbot.services.head_tracker.camera_motion import CameraMotionMonitor, CameraMotionSettings


def test_settings_reject_bad_values():
    with pytest.raises(ValueError, match="stride_px"):
        CameraMotionSettings(stride_px=0)
    with pytest.raises(ValueError, match="max_head_shift_m"):
        CameraMotionSettings(max_head_shift_m=0.0)


def test_without_a_static_model_nothing_is_judged():
    mon = CameraMotionMonitor((365.0, 365.0, 256.0, 212.0))
    assert not mon.ready
    assert mon.check(np.zeros((424, 512), np.uint16), None, 0.12) is False
    # A frame of nothing but the head's surroundings cut away: no static pixels, no model.
    mon.add_reference_frame(np.zeros((424, 512), np.uint16))
    assert mon.build(np.array([0.0, 0.0, 1.0]), 0.12) == 0 and not mon.ready


def _bump() -> np.ndarray:
    """2 mm and 0.2 deg, both along oblique axes."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(0.2) * np.array([0.6, 0.8, 0.0])).as_matrix()
    T[:3, 3] = 0.002 * np.array([0.6, 0.0, 0.8])
    return T


@pytest.mark.slow
@pytest.mark.parametrize("noise", ["nominal", "harsh"])
def test_a_bump_of_the_camera_is_flagged_within_half_a_second_and_its_return_too(noise):
    """The simulator's clinic (sim.clinic, layout 1, nominal or harsh noise), the head turning
    about its neck (tests/bench/seated_head.py's motion), the camera knocked by 2 mm / 0.2 deg
    at frame 40 and put back at frame 70. Measured: no flag while still (the fit's apparent
    shift of the head at most 0.6 mm / 0.03 deg nominal, 1.0 mm / 0.1 deg harsh (layout 2),
    against the 1.5 mm / 0.15 deg thresholds), flagged at once (the knock shows the head 5 mm
    away, past twice the threshold: the quick check before the pose flags it on the knock's
    frame, nominal, or the next full check 2 frames later, harsh; it was 6 frames with three
    checks to confirm), the knock estimated within 0.43 mm / 0.011 deg at the head nominal,
    0.93 mm / 0.013 deg harsh (as good as the still camera's wander, not better)."""
    from bench.seated_head import FPS, HOLD, neck_motion

    from tmsbot.services.head_tracker.tracker import TRACKING, HeadTracker, TrackerSettings
    from tmsbot.sim.clinic_rig import ClinicRig

    rig = ClinicRig(1, "average", noise)
    T_world_cam0 = rig.T_world_cam.copy()
    bump = _bump()
    tracker = None
    results = []
    for k in range(100):
        rig.T_world_cam = T_world_cam0 @ bump if 40 <= k < 70 else T_world_cam0
        t_s = max(0.0, (k - HOLD) / FPS)
        f = rig.frame(k / FPS, rig.T_world_head0 @ neck_motion(t_s))
        if tracker is None:
            tracker = HeadTracker(f.intrinsics, TrackerSettings())
        results.append(tracker.update(f.depth_mm, int(k * 1e9 / FPS)))
        tracker.fuse_pending()
    first_tracked = next(k for k, r in enumerate(results) if r.state == TRACKING)
    assert all(r.state == TRACKING for r in results[first_tracked:])  # the loop holds
    assert not any(r.camera_moved for r in results[:40])
    flagged = next(k for k in range(40, 70) if results[k].camera_moved)
    assert flagged - 40 <= 2
    assert all(r.camera_moved for r in results[flagged:70])
    back = next(k for k in range(70, 100) if not results[k].camera_moved)
    assert back - 70 <= 0.5 * FPS and not any(r.camera_moved for r in results[back:])
    # While knocked, the estimate is the camera's displacement: static points p0 of the old
    # camera are at inv(bump) @ p0 in the knocked one, so bump @ T_cam_cam0 is the error.
    # Judged at the head (the static scene's fit pins the camera's origin less well).
    E = bump @ results[68].T_cam_cam0
    c = tracker.reference.T_cam_head0[:3, 3]
    shift_mm = np.linalg.norm(E[:3, :3] @ c + E[:3, 3] - c) * 1e3
    angle_deg = np.degrees(rotation_angle_rad(E[:3, :3]))
    assert shift_mm < {"nominal": 0.8, "harsh": 1.2}[noise] and angle_deg < 0.05, (
        shift_mm,
        angle_deg,
    )


def _wall_mm(rng, tilt_rad: float = 0.0) -> np.ndarray:
    """A 512 x 424 frame of a frontal wall 1.5 m away (1.5 mm noise), seen by a camera turned
    by ``tilt_rad`` about its x axis (the wall's depth then changes along the rows)."""
    fy, cy = 365.0, 212.0
    v = (np.arange(424)[:, None] - cy) / fy
    # The plane z = 1.5 of the old camera in the turned one: n . p = 1.5, n = (0, sin, cos).
    z = 1.5 / (np.cos(tilt_rad) + v * np.sin(tilt_rad))
    z = np.broadcast_to(z, (424, 512)) + rng.normal(0.0, 0.0015, (424, 512))
    return np.rint(z * 1e3).astype(np.uint16)


def test_a_plain_wall_pins_three_directions_and_sees_a_tilt():
    """A wall alone fixes the depth and two tilts, not a slide along itself: those three are
    estimated (no false flag from the free ones), and a 0.2 deg tilt is flagged."""
    rng = np.random.default_rng(5)
    k = (365.0, 365.0, 256.0, 212.0)
    mon = CameraMotionMonitor(k)
    for _ in range(8):
        mon.add_reference_frame(_wall_mm(rng))
    assert mon.build(np.array([0.0, 0.0, 1.0]), 0.12) > 1000
    flags = [mon.check(_wall_mm(rng), np.array([0.0, 0.0, 1.0]), 0.12) for _ in range(20)]
    assert not any(flags) and mon.observable_directions == 3
    assert mon.head_shift_m < 0.5e-3 and mon.rotation_deg < 0.02
    flags = [mon.check(_wall_mm(rng, np.radians(0.2)), None, 0.12) for _ in range(10)]
    # Checked every second frame, three checks in a row: flagged by the sixth frame.
    assert flags[5] and all(flags[5:])
    np.testing.assert_allclose(mon.rotation_deg, 0.2, atol=0.02)


def test_the_quick_check_flags_a_large_move_at_once_and_leaves_small_ones_to_the_checks():
    """Before the pose goes out: a tilt past twice a threshold is a move on its frame (0.5 deg:
    the head 1 m away appears 8.7 mm off); a tilt past the threshold but not twice it (0.1 deg,
    1.7 mm) is not the quick check's to judge, nor is a still camera, whose estimate it leaves
    as it was."""
    rng = np.random.default_rng(7)
    k = (365.0, 365.0, 256.0, 212.0)
    head = np.array([0.0, 0.0, 1.0])
    mon = CameraMotionMonitor(k)
    for _ in range(8):
        mon.add_reference_frame(_wall_mm(rng))
    assert mon.build(head, 0.12) > 1000
    for _ in range(3):
        mon.check(_wall_mm(rng), head, 0.12)
    T0 = mon.T_cam_cam0.copy()
    assert not any(mon.quick_check(_wall_mm(rng), head, 0.12) for _ in range(10))
    np.testing.assert_array_equal(mon.T_cam_cam0, T0)
    assert not any(mon.quick_check(_wall_mm(rng, np.radians(0.1)), head, 0.12) for _ in range(5))
    assert not mon.moved
    assert mon.quick_check(_wall_mm(rng, np.radians(0.5)), head, 0.12)
    assert mon.moved and mon.rotation_deg > 0.3
    off = CameraMotionMonitor(k, CameraMotionSettings(quick_points=0))
    off.add_reference_frame(_wall_mm(rng))
    off.build(head, 0.12)
    assert not off.quick_check(_wall_mm(rng, np.radians(0.5)), head, 0.12)
    with pytest.raises(ValueError, match="instant_factor"):
        CameraMotionSettings(instant_factor=0.5)
