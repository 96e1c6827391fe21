"""Tests for sim/kinect.py: depth geometry against truth, noise model, range limits, IR board."""

import cv2
import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.sim.head_model import head_mesh
from tmsbot.sim.kinect import KINECT_V2, DepthRenderer, Intrinsics, KinectNoise
from tmsbot.sim.kinect_scene import board_inner_corners

# Head facing the camera: head +x (nose) -> camera -z, head +y (left ear) -> camera +x,
# head +z (up) -> camera -y.
R_CAM_FACING = np.column_stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def T_cam_head(distance_m, rotvec=(0.0, 0.0, 0.0), offset=(0.0, 0.0)):
    T = np.eye(4)
    T[:3, :3] = R_CAM_FACING @ Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = [offset[0], offset[1], distance_m]
    return T


@pytest.fixture(scope="module")
def head():
    return head_mesh()


def back_project(depth_mm, K=KINECT_V2):
    v, u = np.nonzero(depth_mm)
    z = depth_mm[v, u] / 1000.0
    return np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], axis=1)


def head_scene(head, T):
    v, f = head
    vt = v @ T[:3, :3].T + T[:3, 3]
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(vt.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32))
    )
    return scene


@pytest.mark.parametrize(
    "distance,rotvec",
    [(1.0, (0, 0, 0)), (1.2, (0.0, 0.0, 0.6)), (0.8, (0.3, -0.2, 0.1)), (1.5, (0.0, 0.4, -0.5))],
)
def test_depth_points_lie_on_head_at_true_pose(head, distance, rotvec):
    # World = camera frame here; a non-identity camera pose is tested below.
    r = DepthRenderer(seed=3)
    r.add_mesh("head", *head)
    T = T_cam_head(distance, rotvec, offset=(0.05, -0.03))
    r.set_pose("head", T)
    frame = r.render(np.eye(4))
    pts = back_project(frame.depth_mm)
    assert len(pts) > 1500
    sd = head_scene(head, T).compute_signed_distance(o3d.core.Tensor(pts.astype(np.float32)))
    sd = sd.numpy()
    sigma = 0.0015 * distance**2
    assert np.median(np.abs(sd)) < 2e-3
    assert abs(np.mean(sd)) < 0.25 * sigma  # unbiased within a quarter sigma
    # depth errors along the ray are ~sigma; the surface distance is at most that
    assert np.sqrt(np.mean(sd**2)) < 1.5 * sigma + 0.0005


def test_noise_free_depth_is_exact_and_camera_pose_is_honoured(head):
    r = DepthRenderer(noise=KinectNoise.off())
    r.add_mesh("head", *head)
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = Rotation.from_rotvec([0.1, -0.3, 0.2]).as_matrix()
    T_world_cam[:3, 3] = [0.4, -0.2, 0.1]
    T_ch = T_cam_head(1.1, (0.1, 0.2, 0.3))
    r.set_pose("head", T_world_cam @ T_ch)
    frame = r.render(T_world_cam)
    valid = frame.depth_mm > 0
    np.testing.assert_array_equal(valid, frame.truth_depth_m > 0)
    np.testing.assert_array_equal(
        frame.depth_mm[valid], np.rint(frame.truth_depth_m[valid] * 1000.0).astype(np.uint16)
    )
    pts = back_project(frame.depth_mm)
    # quantisation only: within 0.5 mm along the ray
    d = head_scene(head, T_ch).compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    assert d.max() < 6e-4
    exact = (
        np.stack(
            [
                (np.nonzero(valid)[1] - KINECT_V2.cx) / KINECT_V2.fx,
                (np.nonzero(valid)[0] - KINECT_V2.cy) / KINECT_V2.fy,
                np.ones(valid.sum()),
            ],
            1,
        )
        * frame.truth_depth_m[valid][:, None]
    )
    d = head_scene(head, T_ch).compute_distance(o3d.core.Tensor(exact.astype(np.float32))).numpy()
    assert d.max() < 2e-5


def test_range_limits_give_zero(head):
    for distance in (0.35, 4.8):
        r = DepthRenderer(noise=KinectNoise.off())
        r.add_mesh("head", *head)
        r.set_pose("head", T_cam_head(distance))
        frame = r.render(np.eye(4))
        assert (frame.truth_depth_m > 0).sum() > 100  # it was hit ...
        assert frame.depth_mm.max() == 0  # ... but is out of range


def test_grazing_angles_and_edges_are_missing(head):
    noisy = DepthRenderer(noise=KinectNoise(sigma_at_1m_m=0.0, dropout_prob=0.0))
    noisy.add_mesh("head", *head)
    noisy.set_pose("head", T_cam_head(1.0))
    frame = noisy.render(np.eye(4))
    hit = frame.truth_depth_m > 0
    valid = frame.depth_mm > 0
    assert valid.sum() < hit.sum() * 0.97
    assert not np.any(valid & ~hit)
    # the silhouette ring is gone: no valid pixel touches a background pixel
    bg = np.pad(~hit, 1, constant_values=True)
    touching = bg[:-2, 1:-1] | bg[2:, 1:-1] | bg[1:-1, :-2] | bg[1:-1, 2:]
    assert not np.any(valid & touching)


def test_noise_is_seeded_and_grows_with_depth(head):
    def residual_std(distance, seed):
        r = DepthRenderer(noise=KinectNoise(max_incidence_deg=60.0), seed=seed)
        r.add_mesh("head", *head)
        r.set_pose("head", T_cam_head(distance))
        f = r.render(np.eye(4))
        v = f.depth_mm > 0
        return np.std(f.depth_mm[v] / 1000.0 - f.truth_depth_m[v]), f.depth_mm

    s1, a = residual_std(1.0, 0)
    _, b = residual_std(1.0, 0)
    _, c = residual_std(1.0, 1)
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    s2, _ = residual_std(2.0, 0)
    np.testing.assert_allclose(s1, 0.0015, rtol=0.15)
    np.testing.assert_allclose(s2 / s1, 4.0, rtol=0.2)


def test_occlusion_nearest_object_wins(head):
    r = DepthRenderer(noise=KinectNoise.off())
    r.add_mesh("head", *head)
    r.add_plane_board("board", 5, 4, 0.04, 0.01)
    r.set_pose("head", T_cam_head(1.2))
    Tb = np.eye(4)
    Tb[:3, :3] = np.diag([1.0, -1.0, -1.0])
    Tb[:3, 3] = [0.0, 0.0, 0.8]
    r.set_pose("board", Tb)
    f = r.render(np.eye(4))
    assert f.object_ids[212, 256] == r.names.index("board")
    np.testing.assert_allclose(f.truth_depth_m[212, 256], 0.8, atol=1e-6)
    r.set_visible("board", False)
    f = r.render(np.eye(4))
    assert f.object_ids[212, 256] == r.names.index("head")


@pytest.mark.parametrize(
    "rotvec,position",
    [
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.7)),
        ((0.35, 0.0, 0.0), (0.05, 0.02, 0.8)),
        ((0.0, -0.4, 0.2), (-0.06, 0.0, 0.9)),
        ((0.3, 0.3, 1.0), (0.0, -0.05, 0.75)),
    ],
)
def test_checkerboard_corners_found_in_ir(rotvec, position):
    cols, rows, square = 8, 6, 0.03
    r = DepthRenderer(seed=1)
    r.add_plane_board("board", cols, rows, square, 0.02)
    T = np.eye(4)
    # board z (printed face) towards the camera
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = position
    r.set_pose("board", T)
    f = r.render(np.eye(4))
    img = cv2.normalize(f.ir, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    ok, corners = cv2.findChessboardCorners(img, (cols - 1, rows - 1))
    assert ok
    corners = cv2.cornerSubPix(
        img,
        corners,
        (3, 3),
        (-1, -1),
        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3),
    ).reshape(-1, 2)
    obj = board_inner_corners(cols, rows, square) @ T[:3, :3].T + T[:3, 3]
    uv = obj[:, :2] / obj[:, 2:] * [KINECT_V2.fx, KINECT_V2.fy] + [KINECT_V2.cx, KINECT_V2.cy]
    # OpenCV may order the grid from either end: match each detection to its nearest truth
    d = np.linalg.norm(corners[:, None, :] - uv[None, :, :], axis=2).min(axis=1)
    assert np.median(d) < 0.3 and d.max() < 1.0  # pixels


def test_back_face_of_board_is_uniform():
    r = DepthRenderer(noise=KinectNoise.off())
    r.add_plane_board("board", 8, 6, 0.03, 0.02)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.8]  # z away from the camera: back face visible
    r.set_pose("board", T)
    f = r.render(np.eye(4))
    vals = f.ir[f.object_ids == 0]
    assert vals.size > 1000 and np.ptp(vals) <= 0.05 * vals.max()


def test_input_validation():
    r = DepthRenderer(Intrinsics())
    with pytest.raises(ValueError, match=r"vertices must be \(V, 3\)"):
        r.add_mesh("x", np.zeros((3, 2)), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="triangles index outside"):
        r.add_mesh("x", np.zeros((3, 3)), np.array([[0, 1, 3]]))
    with pytest.raises(ValueError, match="unknown object"):
        r.set_pose("nothing", np.eye(4))
    r.add_plane_board("b", 3, 3, 0.02, 0.0)
    with pytest.raises(ValueError, match="already exists"):
        r.add_plane_board("b", 3, 3, 0.02, 0.0)
    with pytest.raises(ValueError, match=r"T_world_obj must be \(4, 4\), got \(3, 4\)"):
        r.set_pose("b", np.eye(4)[:3])
    with pytest.raises(ValueError, match="reflection"):
        r.set_pose("b", np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="T_world_cam"):
        r.render(np.full((4, 4), np.nan))


def test_static_meshes_render_as_the_same_meshes_cast_each_frame(head):
    # The cached static background (add_mesh static=True) gives the frames casting it every
    # frame gives, and follows a moved camera or a static mesh moved by set_pose.
    v, f = head
    box_v = np.array([[x, y, 0.0] for x in (-2.0, 2.0) for y in (-2.0, 2.0)])
    box_f = np.array([[0, 1, 3], [0, 3, 2]])
    rs = []
    for static in (False, True):
        r = DepthRenderer(KINECT_V2, "nominal", seed=3)
        r.add_mesh("wall", box_v, box_f, static=static)
        r.add_mesh("head", v, f)
        rs.append(r)
    T_wall = np.eye(4)
    T_wall[2, 3] = 1.8
    T_head = np.eye(4)
    T_head[:3, :3] = Rotation.from_euler("y", -90, degrees=True).as_matrix()
    T_head[2, 3] = 1.0
    T_cam = np.eye(4)
    for step in range(3):
        if step == 1:
            T_cam[0, 3] = 0.05  # the camera moves: the cache is rebuilt
        if step == 2:
            T_wall[2, 3] = 2.0  # the wall moves
        out = []
        for r in rs:
            r.set_pose("wall", T_wall)
            r.set_pose("head", T_head)
            out.append(r.render(T_cam, with_ir=False))
        assert np.array_equal(out[0].depth_mm, out[1].depth_mm), step
        assert np.array_equal(out[0].object_ids, out[1].object_ids), step
        assert (out[1].object_ids == 0).sum() > 100000
    with pytest.raises(ValueError, match="static mesh cannot have deformable"):
        rs[1].add_mesh("other", v, f, static=True, deformable=np.ones(len(v), dtype=bool))


def _wall_and_head(head, noise, K=0):
    v, f = head
    box_v = np.array([[x, y, 0.0] for x in (-2.0, 2.0) for y in (-2.0, 2.0)])
    r = DepthRenderer(KINECT_V2, noise, seed=5)
    r.add_mesh("wall", box_v, np.array([[0, 1, 3], [0, 3, 2]]), static=True)
    r.add_mesh("head", v, f)
    T_wall = np.eye(4)
    T_wall[2, 3] = 1.8
    r.set_pose("wall", T_wall)
    r.set_pose("head", T_cam_head(1.0))
    r.outside_clip_frames = K
    return r


def test_clip_casts_and_measures_only_inside_it(head):
    # An exact sensor: inside the clip the same depth as the whole image, outside it 0.
    whole = _wall_and_head(head, KinectNoise.off()).render(np.eye(4), with_ir=False)
    r = _wall_and_head(head, KinectNoise.off())
    r.clip = (200, 320, 150, 280)
    f = r.render(np.eye(4), with_ir=False)
    inside = np.zeros(f.depth_mm.shape, dtype=bool)
    inside[150:280, 200:320] = True
    assert np.array_equal(f.depth_mm[inside], whole.depth_mm[inside])
    assert not f.depth_mm[~inside].any()
    assert (f.object_ids[inside] == 1).sum() > 3000  # the head is in it


def test_outside_the_clip_comes_from_the_last_whole_frames_of_this_camera_pose(head):
    # K whole frames per camera pose, then the clip only, the rest from one of the K.
    r = _wall_and_head(head, "nominal", K=3)
    r.clip = clip = (200, 320, 150, 280)
    outside = np.ones((KINECT_V2.height, KINECT_V2.width), dtype=bool)
    outside[150:280, 200:320] = False
    T_cam = np.eye(4)
    kept = [r.render(T_cam, with_ir=False).depth_mm for _ in range(3)]
    assert all((k[outside] > 0).mean() > 0.95 for k in kept)  # whole frames: the wall
    assert not np.array_equal(kept[0], kept[1])  # each its own noise
    picks = set()
    for _ in range(12):
        d = r.render(T_cam, with_ir=False).depth_mm
        same = [i for i, k in enumerate(kept) if np.array_equal(d[outside], k[outside])]
        assert len(same) == 1
        picks.add(same[0])
        assert not any(np.array_equal(d[~outside], k[~outside]) for k in kept)  # fresh inside
    assert len(picks) > 1
    T_cam[0, 3] = 0.01  # the camera moved: whole frames again, none of the old ones
    d = r.render(T_cam, with_ir=False).depth_mm
    assert not any(np.array_equal(d[outside], k[outside]) for k in kept)
    assert (d[outside] > 0).mean() > 0.95
    assert r.clip == clip
