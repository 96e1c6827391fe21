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
    with pytest.raises(ValueError, match="behind_margin_m"):
        LocaliseSettings(behind_margin_m=0.0)
    with pytest.raises(ValueError, match="unknown_weight <= ring_weight"):
        LocaliseSettings(unknown_weight=5.0)
    with pytest.raises(ValueError, match="hole_fill_weight"):
        LocaliseSettings(hole_fill_weight=1.5)
    with pytest.raises(ValueError, match="n_hypotheses"):
        LocaliseSettings(n_hypotheses=0)


# ----- a seated person in a room (issue 28) -------------------------------------------------
# Scenes built from analytic surfaces: ellipsoids (head, neck, torso) and camera-facing
# rectangles (walls, a cabinet front, a door post), nearest surface wins, Gaussian noise.
HEAD_RADII_M = (0.075, 0.11, 0.09)


def _rays():
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    return np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)], -1)


def ellipsoid_m(centre, radii):
    """(H, W) depth (m) of an axis-aligned ellipsoid in the camera frame, inf where missed."""
    d = _rays()
    A = np.diag(1.0 / np.asarray(radii, float) ** 2)
    c = np.asarray(centre, float)
    a = np.einsum("hwi,ij,hwj->hw", d, A, d)
    b = -2.0 * np.einsum("hwi,ij,j->hw", d, A, c)
    disc = b * b - 4.0 * a * (c @ A @ c - 1.0)
    return np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a), np.inf)


def rect_m(z_m, x0, y0, x1, y1):
    """(H, W) depth (m) of a camera-facing rectangle at ``z_m`` over camera x0..x1, y0..y1 (m)."""
    d = _rays()
    x, y = d[..., 0] * z_m, d[..., 1] * z_m
    return np.where((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1), z_m, np.inf)


def wall_m(z_m):
    return rect_m(z_m, -50.0, -50.0, 50.0, 50.0)


def compose(layers, rng, noise_mm=1.5):
    """uint16 depth (mm) of the nearest of ``layers``, 0 where none is hit."""
    z = np.min(np.stack(layers), axis=0)
    hit = np.isfinite(z)
    mm = np.where(hit, z * 1000.0 + rng.normal(0.0, noise_mm, z.shape), 0.0)
    return np.clip(np.rint(mm), 0, 65535).astype(np.uint16)


def centre_error_mm(box, centre):
    assert box is not None, "no head found"
    return float(np.linalg.norm(box.centre_cam(*K4) - np.asarray(centre)) * 1e3)


def test_head_found_with_a_wall_in_band_behind_it():
    """A head at 0.65 m, a wall at 1.4 m (inside the default 0.4-1.6 m band), as on the real
    Kinect frame of issue 28. The band-based filter before it returned None here (the wall
    filled the ring: every candidate scored below 0.3); run once against that code."""
    rng = np.random.default_rng(11)
    centre = (0.02, -0.03, 0.65)
    depth = compose([ellipsoid_m(centre, HEAD_RADII_M), wall_m(1.4)], rng)
    box = localise_head(depth, *K4, SYMMETRIC)
    assert centre_error_mm(box, centre) < 10.0
    assert box.hypotheses[box.winner].penalty < 0.05  # the wall is background, not penalised


def _patch_bordered_by_blank_margin(layers, rng):
    """``layers`` over a wall at 2.2 m (past the band), with a patch of wall at 1.52 m (in
    the band) in the top-right corner, bordered above and to the right by the sensor's blank
    margin (invalid pixels) and elsewhere by the far wall."""
    depth = compose([*layers, wall_m(2.2)], rng)
    patch = compose([wall_m(1.52)], rng)
    depth[:110, 400:] = patch[:110, 400:]
    depth[:, 470:] = 0
    depth[:28, :] = 0
    return depth


def test_wall_patch_bordered_by_blank_margin_is_not_a_head():
    """The patch alone gives no head; beside a real head the head wins. The band-based filter
    took the patch for a head in both (box at u=450, v=54, 1.52 m, score 0.69, where the real
    frame of issue 28 gave 1.52 m and 0.54): invalid pixels and pixels past the band counted
    as background there; run once against that code."""
    rng = np.random.default_rng(12)
    assert localise_head(_patch_bordered_by_blank_margin([], rng), *K4) is None
    centre = (-0.05, 0.0, 0.65)
    depth = _patch_bordered_by_blank_margin([ellipsoid_m(centre, HEAD_RADII_M)], rng)
    box = localise_head(depth, *K4, SYMMETRIC)
    assert centre_error_mm(box, centre) < 10.0


def test_unknown_pixels_never_score_better_than_background():
    """The same head with the ring behind it seen (a far wall), invalid, or off the image: the
    filter score never rises when what is around the head becomes unknown. The band-based
    filter found no head with the wall (at 1.5 m, in its band) and scored 0.59 with nothing
    around: unknown scored better than seen background there; run once against that code."""
    rng = np.random.default_rng(13)
    centre = (0.0, 0.0, 0.9)
    head = ellipsoid_m(centre, HEAD_RADII_M)
    seen = localise_head(compose([head, wall_m(1.5)], rng), *K4, SYMMETRIC)
    blank = localise_head(compose([head], rng), *K4, SYMMETRIC)
    assert seen is not None and blank is not None
    assert blank.score < seen.score
    # Off the image: the same head near the top border (its ring's top cut off).
    top = (0.0, (8 - K.cy) / K.fy * 0.9 + 0.11 * 1.2, 0.9)
    cut = localise_head(compose([ellipsoid_m(top, HEAD_RADII_M), wall_m(1.5)], rng), *K4, SYMMETRIC)
    assert cut is not None and cut.score < seen.score


def test_head_above_a_torso_and_shoulders():
    """Neck and torso below the head, at and behind the head's depth, a wall at 1.3 m (in the
    band). The band-based filter returned None here (the in-band wall); run once against that
    code. The centre stays within 10 mm: the neck and shoulders do not pull it down."""
    rng = np.random.default_rng(14)
    c = np.array([0.0, -0.05, 0.9])
    layers = [
        ellipsoid_m(c, HEAD_RADII_M),
        ellipsoid_m(c + [0.0, 0.13, 0.03], (0.05, 0.1, 0.05)),  # neck
        ellipsoid_m(c + [0.0, 0.43, 0.06], (0.21, 0.26, 0.12)),  # torso, shoulders 0.17 m below
        wall_m(1.3),
    ]
    box = localise_head(compose(layers, rng), *K4, SYMMETRIC)
    assert centre_error_mm(box, c) < 10.0


def _border_objects():
    """A cabinet front at 1.55 m cut by the right image border and a door post at 1.45 m cut
    by the left one (both inside the band), a wall at 2.5 m."""
    x_right = (K.width - 1 - K.cx) / K.fx * 1.55
    x_left = -K.cx / K.fx * 1.45
    return [
        rect_m(1.55, x_right - 0.3, -0.2, x_right + 1.0, 2.0),
        rect_m(1.45, x_left - 1.0, -3.0, x_left + 0.08, 3.0),
        wall_m(2.5),
    ]


def test_objects_cut_by_the_image_border_are_not_heads():
    """Alone they give no head; with a head in view the head wins. The band-based filter
    took the cabinet for a head in both (u=460, v=190, 1.55 m, score 0.71-0.72); run once
    against that code."""
    rng = np.random.default_rng(15)
    assert localise_head(compose(_border_objects(), rng), *K4) is None
    centre = (-0.1, 0.0, 0.8)
    depth = compose([ellipsoid_m(centre, HEAD_RADII_M), *_border_objects()], rng)
    box = localise_head(depth, *K4, SYMMETRIC)
    assert centre_error_mm(box, centre) < 10.0


def test_a_head_sized_board_loses_to_the_head_and_the_log_line_says_why():
    """A flat board of head size, isolated in front of a wall (the calibration board, a
    tablet), fills its box better than a head does, so the filter may rank it first; the head
    template rejects it as flat. The log line names the winner and every hypothesis. The
    band-based filter found no head here (the wall at 1.5 m is in its band); run once against
    that code."""
    rng = np.random.default_rng(16)
    centre = (-0.12, 0.0, 0.8)
    board = rect_m(1.0, 0.1, -0.1, 0.25, 0.1)
    depth = compose([ellipsoid_m(centre, HEAD_RADII_M), board, wall_m(1.5)], rng)
    box = localise_head(depth, *K4, SYMMETRIC)
    assert centre_error_mm(box, centre) < 10.0
    assert len(box.hypotheses) >= 2
    on_board = [h for h in box.hypotheses if h.u > K.cx + 0.1 * K.fx]
    assert on_board and all(h.template.reason == "flat" for h in on_board)
    assert max(h.score for h in on_board) > box.hypotheses[box.winner].score - 0.2
    line = box.log_line()
    assert line.startswith("event=head_localised ")
    assert f" winner={box.winner} " in line and f" n_hypotheses={len(box.hypotheses)} " in line
    assert all(f" h{i}=(" in line for i in range(len(box.hypotheses)))
    assert "flat" in line and "\n" not in line
    assert all("=" in token for token in line.split(" "))  # key=value throughout


@pytest.mark.parametrize(
    ("seed", "head", "noise"), [(3, "small_round", "nominal"), (8, "long_narrow", "harsh")]
)
def test_clinic_scenes(seed, head, noise):
    """Seeded clinic frames (sim.clinic: torso, neck, chair and headrest, walls, door, cabinet,
    cart) at the default camera, default settings: the head centre within 40 mm (the bench,
    tests/bench/localise_clinic.py, runs 200 of them a profile). The band-based filter was
    393 mm off on seed 3 (the chest) and 4 mm on seed 8; run once against that code."""
    from tmsbot.sim.clinic_rig import render_clinic_frame

    fr = render_clinic_frame(seed, head=head, noise=noise)
    k = fr.intrinsics
    box = localise_head(fr.depth_mm, k.fx, k.fy, k.cx, k.cy)
    assert box is not None
    err = np.linalg.norm(box.centre_cam(k.fx, k.fy, k.cx, k.cy) - fr.T_cam_head[:3, 3])
    assert err < 0.04, f"centre error {err * 1e3:.1f} mm"
