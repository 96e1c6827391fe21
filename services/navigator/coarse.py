"""Coarse starts of the face registration: from fiducials (Kabsch), from the one thing a
markerless set-up guarantees (a grid of poses that show the camera the face, each scored by a
short ICP), or from FPFH features and RANSAC (open3d)."""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import make_transform
from tmsbot.services.navigator.head_model import ScalpSurface
from tmsbot.services.navigator.refine import o3d_point_cloud
from tmsbot.services.navigator.registration_types import RegistrationSettings, check_cancel


def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(4, 4) the rigid transform taking points ``src`` (k, 3) onto ``dst`` (k, 3), k >= 3."""
    a, b = np.asarray(src, float), np.asarray(dst, float)
    ca, cb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return make_transform(R, cb - R @ ca)


def coarse_fpfh_ransac(
    face_m: np.ndarray,
    face_normals: np.ndarray,
    cloud_m: np.ndarray,
    s: RegistrationSettings,
    voxel_mm: float | None = None,
    seed: int = 0,
) -> np.ndarray:
    """(4, 4) a coarse ``T_frame_mri`` from FPFH features and RANSAC (open3d), no human."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    voxel = (s.voxel_mm if voxel_mm is None else voxel_mm) * 1e-3
    o3d.utility.random.seed(int(seed))
    src = o3d_point_cloud(face_m, face_normals).voxel_down_sample(voxel)
    dst = o3d_point_cloud(cloud_m).voxel_down_sample(voxel)
    dst.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    dst.orient_normals_towards_camera_location(np.zeros(3))
    param = o3d.geometry.KDTreeSearchParamHybrid(radius=s.feature_radius_mm * 1e-3, max_nn=100)
    f_src = reg.compute_fpfh_feature(src, param)
    f_dst = reg.compute_fpfh_feature(dst, param)
    result = reg.registration_ransac_based_on_feature_matching(
        src,
        dst,
        f_src,
        f_dst,
        False,
        2.0 * voxel,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(2.0 * voxel),
        ],
        reg.RANSACConvergenceCriteria(s.ransac_iterations, 0.999),
    )
    return np.asarray(result.transformation)


def faces_viewpoint(T: np.ndarray, viewpoint_m: np.ndarray | None, face_m: np.ndarray) -> bool:
    """Whether the MRI's anterior axis (RAS +y), placed by ``T``, points toward the viewpoint:
    a markerless registration needs the face in view, so a fit showing the camera the back of
    the head is wrong whatever its residuals."""
    if viewpoint_m is None:
        return True
    centre = T[:3, :3] @ face_m.mean(axis=0) + T[:3, 3]
    return float(T[:3, 1] @ (np.asarray(viewpoint_m) - centre)) > 0.0


def coarse_view_grid(
    scalp: ScalpSurface,
    face_m: np.ndarray,
    face_normals: np.ndarray,
    cloud_m: np.ndarray,
    s: RegistrationSettings,
    viewpoint_m: np.ndarray,
    cancel=None,
) -> list[np.ndarray]:
    """Starts ``T_frame_mri`` from the one thing a markerless set-up guarantees: the camera
    sees the face. The MRI's anterior axis is put within ``grid_cone_deg`` of the direction to
    the camera (a cone of directions) at every roll about it (``grid_roll_deg`` steps), the
    head's centre ~70 mm behind the cloud's centroid along the view; each start is scored by
    a short ICP, best first."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    vp = np.asarray(viewpoint_m, dtype=np.float64)
    centroid = cloud_m.mean(axis=0)
    view = centroid - vp
    view /= np.linalg.norm(view)
    head_centre = centroid + 0.07 * view  # the visible surface is in front of the centre
    mri_centre = scalp.centre_mm * 1e-3
    # Directions of the MRI's +y (anterior) in the frame: toward the camera, within the cone.
    toward = -view
    helper = np.array([1.0, 0.0, 0.0]) if abs(toward[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(toward, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(toward, e1)
    dirs = [toward]
    for tilt in np.radians(np.arange(s.grid_cone_step_deg, s.grid_cone_deg + 1e-9,
                                     s.grid_cone_step_deg)):  # fmt: skip
        for az in np.radians(np.arange(0.0, 360.0, 60.0)):
            dirs.append(np.cos(tilt) * toward + np.sin(tilt) * (np.cos(az) * e1 + np.sin(az) * e2))
    sub = face_m[:: max(1, len(face_m) // 800)]
    sub_n = face_normals[:: max(1, len(face_m) // 800)]
    src = o3d_point_cloud(sub, sub_n)
    dst = o3d_point_cloud(cloud_m).voxel_down_sample(s.voxel_mm * 1e-3)
    dst.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=3 * s.voxel_mm * 1e-3, max_nn=30)
    )
    scored = []
    for y_axis in dirs:
        check_cancel(cancel)
        a = np.array([0.0, 0.0, 1.0]) if abs(y_axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x0 = np.cross(y_axis, a)
        x0 /= np.linalg.norm(x0)
        for roll in np.radians(np.arange(0.0, 360.0, s.grid_roll_deg)):
            x = np.cos(roll) * x0 + np.sin(roll) * np.cross(y_axis, x0)
            R = np.stack([x, y_axis, np.cross(x, y_axis)], axis=1)  # columns: RAS axes
            T = make_transform(R, head_centre - R @ mri_centre)
            for d_mm in (25.0, 10.0):
                T = np.asarray(
                    reg.registration_icp(
                        src, dst, d_mm * 1e-3, T,
                        reg.TransformationEstimationPointToPlane(),
                        reg.ICPConvergenceCriteria(1e-6, 1e-6, 15),
                    ).transformation
                )  # fmt: skip
            fit = reg.evaluate_registration(src, dst, 0.5 * s.inlier_mm * 1e-3, T)
            scored.append((fit.fitness, T))
    scored.sort(key=lambda x: -x[0])
    return [T for _, T in scored]
