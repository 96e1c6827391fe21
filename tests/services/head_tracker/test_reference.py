"""Tests of services/head_tracker/reference.py: the reference model's normals."""

import numpy as np

from tmsbot.services.head_tracker.cloud import depth_to_points
from tmsbot.services.head_tracker.reference import _estimate_normals
from tmsbot.sim.head_model import head_mesh
from tmsbot.sim.kinect import DepthRenderer, Intrinsics, KinectNoise


def head_points() -> np.ndarray:
    """A noisy Kinect view of the head model 1 m away, (n, 3) metres in the camera."""
    k = Intrinsics()
    vertices, triangles = head_mesh()
    renderer = DepthRenderer(k, KinectNoise(), seed=1)
    renderer.add_mesh("head", vertices, triangles)
    T = np.eye(4)
    T[:3, :3] = [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]
    T[:3, 3] = [0.02, -0.03, 1.0]
    renderer.set_pose("head", T)
    depth = renderer.render(np.eye(4), with_truth=False).depth_mm
    return depth_to_points(depth, k.fx, k.fy, k.cx, k.cy).astype(np.float64)


def test_normals_match_open3d_and_face_the_camera():
    """The same principal-axis normals as open3d's hybrid search (radius 8 mm, 30 nearest),
    which the tracker no longer imports."""
    import open3d as o3d

    p = head_points()
    ours = _estimate_normals(p, 0.008)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.008, max_nn=30))
    cloud.orient_normals_towards_camera_location(np.zeros(3))
    theirs = np.asarray(cloud.normals)
    np.testing.assert_allclose(np.linalg.norm(ours, axis=1), 1.0, atol=1e-9)
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", ours, theirs), -1.0, 1.0)))
    assert np.percentile(angle, 99) < 0.01 and np.mean(angle > 1.0) < 0.002
    assert np.all(np.einsum("ij,ij->i", ours, -p) >= 0)  # towards the camera


def test_a_lone_point_gets_the_viewing_ray():
    p = np.array([[0.0, 0.0, 1.0], [0.0, 0.001, 1.0], [0.5, 0.5, 1.0]])
    normals = _estimate_normals(p, 0.008)
    np.testing.assert_allclose(normals[2], -p[2] / np.linalg.norm(p[2]))


def test_a_still_head_before_a_crop_full_of_background_builds_its_reference():
    # The head seen from the front at 1 m with a wall 0.3 m behind it filling most of the
    # head's crop (as a headrest, a chair and a wall do in sim.clinic): only the head's depth
    # range judges stillness, and it must be counted against the pixels seen in that range.
    # Counted against the whole crop, every frame was 'moved' and the reference never began.
    from tmsbot.services.head_tracker.localise import HeadBox
    from tmsbot.services.head_tracker.reference import ReferenceBuilder, ReferenceSettings
    from tmsbot.services.head_tracker.segment import SegmentSettings

    k = Intrinsics()
    vertices, triangles = head_mesh()
    r = DepthRenderer(k, KinectNoise(), seed=3)
    r.add_mesh("head", vertices, triangles)
    wall_v = np.array([[x, y, 0.0] for x in (-1.0, 1.0) for y in (-1.0, 1.0)])
    r.add_mesh("wall", wall_v, np.array([[0, 1, 3], [0, 3, 2]]))
    T = np.eye(4)
    T[:3, :3] = [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]
    T[:3, 3] = [0.0, 0.0, 1.0]
    r.set_pose("head", T)
    T_wall = np.eye(4)
    T_wall[2, 3] = 1.3
    r.set_pose("wall", T_wall)
    u, v = int(k.cx), int(k.cy)
    box = HeadBox(u, v, 1.0, u - 110, v - 110, u + 110, v + 110, 0.9, 0.9)
    settings = ReferenceSettings()
    builder = ReferenceBuilder(k.fx, k.fy, k.cx, k.cy, settings, SegmentSettings())
    frames = [r.render(np.eye(4), with_truth=False).depth_mm for _ in range(settings.n_frames)]
    crop = frames[0][box.roi[1] : box.roi[3], box.roi[0] : box.roi[2]]
    assert (np.abs(crop * 1e-3 - 1.3) < 0.02).mean() > 0.5  # mostly wall
    ready = [builder.add(f, box) for f in frames]
    assert ready[-1] and builder.n == settings.n_frames
