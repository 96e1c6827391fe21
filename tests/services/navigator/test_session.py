"""Tests of services/navigator/session.py: frames paired with head poses in the tracker's own
head frame, registered, judged, watched for slip, and the live error against the plan."""

import numpy as np
import pytest
from navigator_scene import camera_frames
from scipy.spatial.transform import Rotation

from tmsbot.schemas.geometry import invert, make_transform
from tmsbot.services.navigator.head_model import scalp_from_volume
from tmsbot.services.navigator.registration import register_face
from tmsbot.services.navigator.session import NavigationSession
from tmsbot.services.navigator.targets import PlannedTarget, T_mri_c_m
from tmsbot.sim.kinect import KINECT_V2
from tmsbot.sim.mri_example import example_target
from tmsbot.sim.mri_phantom import t1_phantom

#: The tracker's head frame H_track against the true head frame: where its reference put it.
T_HTRUE_HTRACK = make_transform(
    Rotation.from_euler("xyz", [4.0, -3.0, 6.0], degrees=True).as_matrix(),
    np.array([0.008, -0.005, 0.011]),
)
#: The robot base in the simulator's camera: the room's up for the expected axes.
T_BASE_CAM_UP = np.eye(4)


@pytest.fixture(scope="module")
def case():
    phantom = t1_phantom("average", voxel_mm=2.0)
    scalp = scalp_from_volume(phantom.data, phantom.affine)
    M = example_target(phantom.head, phantom.T_head_mri)
    target = PlannedTarget("C3", M, "example")
    clouds, T_cam_htrue = camera_frames(phantom.head, n=14, seed=3)
    T_cam_htrack = T_cam_htrue @ T_HTRUE_HTRACK
    T_htrack_mri = invert(T_HTRUE_HTRACK) @ phantom.T_head_mri
    return phantom, scalp, target, clouds, T_cam_htrack, T_htrack_mri


def session_for(case, **kw):
    phantom, scalp, target, clouds, T_cam_htrack, _ = case
    s = NavigationSession(scalp, target, **kw)
    # The room's up in the camera: the library head's +z (H up) seen from the camera.
    T_base_cam = np.linalg.inv(T_cam_htrack @ invert(T_HTRUE_HTRACK))
    s.set_up_from_calibration(T_base_cam)
    return s


#: The simulated Kinect v2's (fx, fy, cx, cy, width, height).
K = (KINECT_V2.fx, KINECT_V2.fy, KINECT_V2.cx, KINECT_V2.cy, KINECT_V2.width, KINECT_V2.height)


def feed(s, clouds, T_cam_head, ref=11, t0=1_000):
    for k, c in enumerate(clouds):
        s.add_frame(t0 + k, c, T_cam_head, ref, K)


@pytest.mark.slow
def test_the_mri_registers_to_the_trackers_frame_within_its_predicted_tre(case):
    phantom, scalp, target, clouds, T_cam_htrack, T_htrack_mri = case
    s = session_for(case, frames=10)
    assert s.cloud_for_registration() is None  # no frames yet
    feed(s, clouds[:10], T_cam_htrack)
    cloud = s.cloud_for_registration()
    assert cloud.frames == 10 and len(cloud.points_m) > 2000
    assert cloud.newest_stamp_ns == 1_009  # the registration's frame, not the newest since
    np.testing.assert_allclose(cloud.viewpoint_m, invert(T_cam_htrack)[:3, 3], atol=1e-9)
    reg = register_face(scalp, cloud.points_m, viewpoint_m=cloud.viewpoint_m)
    verdict = s.judge(reg, cloud)
    assert verdict.state == "accepted", verdict.reason
    q = np.append(s.cortex_mm * 1e-3, 1.0)
    tre_mm = 1e3 * np.linalg.norm((s.T_head_mri @ q - T_htrack_mri @ q)[:3])
    # One view's TRE against its prediction: the bench's ratio over 40 views was 0.83
    # (0.72-1.37 per head); one view may sit at 2.5x either way of it.
    assert tre_mm < 2.0 and 0.4 * tre_mm < verdict.tre_target_mm < 2.5 * tre_mm + 0.3
    np.testing.assert_allclose(
        s.T_head_coil_planned(), s.T_head_mri @ T_mri_c_m(target.matsimnibs), atol=1e-12
    )
    # The live error of a coil exactly on the true plan is the registration's error alone.
    T_base_cam = invert(T_BASE_CAM_UP)
    T_base_coil = T_base_cam @ T_cam_htrack @ T_htrack_mri @ T_mri_c_m(target.matsimnibs)
    errors, on = s.live_error(T_base_cam, T_cam_htrack, T_base_coil)
    assert errors.target_error_mm < 2.5 and errors.angle_from_normal_deg < 1.5

    # Slip: re-fits on the same head are still; the tracker re-initialised 3 mm off is not.
    for k in range(4):
        assert s.slip_update(reg, 5_000 + k) is None
    shifted = T_cam_htrack @ make_transform(np.eye(3), np.array([0.0, 0.003, 0.0]))
    s2 = session_for(case, frames=10, slip_frames=2)
    feed(s2, clouds[:10], T_cam_htrack)
    assert s2.judge(reg, s2.cloud_for_registration()).state == "accepted"
    assert s2.cloud_for_refit() is None  # no fresh frames yet
    events = []
    for k in range(4):
        for j in range(2):
            s2.add_frame(10_000 + 2 * k + j, clouds[10 + (2 * k + j) % 4], shifted, 11, K)
        fresh = s2.cloud_for_refit()
        assert fresh.frames == 2
        refit = register_face(
            scalp, fresh.points_m, T_init=s2.in_use.registration.T_frame_mri,
            viewpoint_m=fresh.viewpoint_m,
        )  # fmt: skip
        events.append(s2.slip_update(refit, 10_000 + 2 * k + 1))
    assert events[:3] == [None] * 3  # a slip is the mean over 4 re-fits
    assert events[-1] is not None and events[-1].drift_mm > 2.0
    assert s2.T_head_mri is None and s2.T_head_coil_planned() is None


def test_a_new_head_reference_drops_the_registration(case):
    phantom, scalp, target, clouds, T_cam_htrack, T_htrack_mri = case
    s = session_for(case, frames=3)
    feed(s, clouds[:3], T_cam_htrack)
    cloud = s.cloud_for_registration()

    class _Fit:  # a registration that is exact, so judging accepts it
        T_frame_mri = T_htrack_mri
        surface_rms_mm, inlier_fraction = 0.4, 0.95
        covariance = np.eye(6) * 1e-10

        def predicted_tre_mm(self, p):
            return np.full(len(np.atleast_2d(p)), 0.3)

    assert s.judge(_Fit(), cloud).state == "accepted" and s.T_head_mri is not None
    assert s.add_frame(9_999, clouds[0], T_cam_htrack, 12, K) is True
    assert s.T_head_mri is None and s.cloud_for_registration() is None


def test_a_refused_fit_is_no_registration(case):
    phantom, scalp, target, clouds, T_cam_htrack, _ = case
    s = session_for(case, frames=2)
    feed(s, clouds[:2], T_cam_htrack)
    v = s.judge(None, s.cloud_for_registration(), "no coarse start shows the camera the face")
    assert v.state == "refused" and "face" in v.reason
    assert s.T_head_mri is None and s.live_error(np.eye(4), T_cam_htrack, np.eye(4)) is None
