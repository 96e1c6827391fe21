"""Tests for services/head_tracker/localise.py."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.services.head_tracker.localise import LocaliseSettings, localise_head
from tmsbot.sim.head_model import head_mesh
from tmsbot.sim.kinect import DepthRenderer, Intrinsics, KinectNoise

K = Intrinsics()
K4 = (K.fx, K.fy, K.cx, K.cy)
# The ellipsoid has no jaw below its centre, and its visible surface lies on average 2/3 of its
# 9 cm depth radius in front of the centre.
SYMMETRIC = LocaliseSettings(centre_below_m=0.0, centre_behind_surface_m=0.06)
# Head facing the camera: nose (+x_H) along -z_cam, left ear (+y_H) along +x_cam, up along -y_cam.
R_CAM_FACING = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def render_ellipsoid(centre, radii, rng, noise_mm=1.5):
    """Analytic depth (uint16 mm) of an axis-aligned ellipsoid in the camera frame."""
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    d = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)], -1)
    A = np.diag(1.0 / np.asarray(radii) ** 2)
    c = np.asarray(centre)
    a = np.einsum("hwi,ij,hwj->hw", d, A, d)
    b = -2.0 * np.einsum("hwi,ij,j->hw", d, A, c)
    disc = b * b - 4.0 * a * (c @ A @ c - 1.0)
    t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a), 0.0)
    z = t * 1000.0 + (t > 0) * rng.normal(0.0, noise_mm, t.shape)
    return np.clip(np.rint(z), 0, 65535).astype(np.uint16)


def sim_head_depth(T_cam_head, seed=0):
    V, F = head_mesh()
    r = DepthRenderer(K, KinectNoise(), seed=seed)
    r.add_mesh("head", V, F)
    r.set_pose("head", T_cam_head)
    return r.render(np.eye(4), with_truth=False).depth_mm


@pytest.mark.parametrize("centre", [(0.0, 0.0, 1.0), (0.12, -0.06, 0.9), (-0.15, 0.08, 1.1)])
def test_ellipsoid_centre_found_laterally(centre):
    rng = np.random.default_rng(1)
    depth = render_ellipsoid(centre, (0.075, 0.11, 0.09), rng)
    box = localise_head(depth, *K4, SYMMETRIC)
    assert box is not None
    p = box.centre_cam(*K4)
    # Lateral within 4 mm (off axis, perspective shifts the silhouette centroid outward).
    np.testing.assert_allclose(p[:2], np.asarray(centre)[:2], atol=4e-3)
    assert abs(p[2] - centre[2]) < 0.01
    assert box.u0 < box.u < box.u1 and box.v0 < box.v < box.v1


@pytest.mark.parametrize(
    ("dist", "yaw_deg"), [(0.9, 0.0), (1.0, -20.0), (1.0, 20.0), (1.1, 10.0), (1.05, 0.0)]
)
def test_sim_head_centre_within_1cm(dist, yaw_deg):
    T = np.eye(4)
    T[:3, :3] = R_CAM_FACING @ Rotation.from_rotvec([0, 0, np.radians(yaw_deg)]).as_matrix()
    T[:3, 3] = [0.03, -0.02, dist]
    box = localise_head(sim_head_depth(T), *K4)
    assert box is not None
    err = np.linalg.norm(box.centre_cam(*K4) - T[:3, 3])
    assert err < 0.01, f"centre error {err * 1e3:.1f} mm"


def test_no_head_cases_return_none():
    empty = np.zeros((K.height, K.width), np.uint16)
    assert localise_head(empty, *K4) is None
    saturated = np.full((K.height, K.width), 65535, np.uint16)
    assert localise_head(saturated, *K4) is None
    wall = np.full((K.height, K.width), 1000, np.uint16)  # in band, but no head-sized blob
    assert localise_head(wall, *K4) is None
    speckle = (np.random.default_rng(0).random((K.height, K.width)) < 0.01) * 1000
    assert localise_head(speckle.astype(np.uint16), *K4) is None


def test_head_in_front_of_wall_outside_band():
    rng = np.random.default_rng(2)
    depth = render_ellipsoid((0.0, 0.0, 1.0), (0.075, 0.11, 0.09), rng)
    depth[depth == 0] = 2500  # a wall 2.5 m away, beyond d_max
    box = localise_head(depth, *K4, SYMMETRIC)
    assert box is not None
    np.testing.assert_allclose(box.centre_cam(*K4)[:2], [0.0, 0.0], atol=2e-3)


def test_rejects_bad_input():
    with pytest.raises(ValueError, match="uint16"):
        localise_head(np.zeros((4, 4), np.float32), *K4)
    with pytest.raises(ValueError, match="d_min_m"):
        LocaliseSettings(d_min_m=2.0, d_max_m=1.0)
