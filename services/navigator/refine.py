"""Robust point-to-plane ICP of the MRI face onto the head cloud (open3d, Tukey's kernel), on
the part of the face the camera saw."""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import project_to_so3
from tmsbot.services.navigator.registration_types import RegistrationSettings


def o3d_point_cloud(points_m: np.ndarray, normals: np.ndarray | None = None):
    """An open3d point cloud of ``points_m`` (n, 3) m, with ``normals`` (n, 3) when given."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_m, np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    return pc


def visible_face(
    T: np.ndarray,
    face_m: np.ndarray,
    face_normals: np.ndarray,
    cloud_m: np.ndarray,
    viewpoint_m: np.ndarray | None,
    near_m: float,
) -> np.ndarray:
    """(n,) bool: the face points that, placed by ``T``, face the viewpoint and have a cloud
    point within ``near_m``: the part of the face the camera saw (the sides of the nose, under
    the chin and the cheeks turned away are not in the cloud, and would pull the fit)."""
    from scipy.spatial import cKDTree

    p = face_m @ T[:3, :3].T + T[:3, 3]
    keep = np.ones(len(p), dtype=bool)
    if viewpoint_m is not None:
        n = face_normals @ T[:3, :3].T
        ray = np.asarray(viewpoint_m, dtype=np.float64) - p
        keep = np.einsum("ij,ij->i", n, ray) > _FACING_COS * np.linalg.norm(ray, axis=1)
    d, _ = cKDTree(cloud_m).query(p)
    return keep & (d < near_m)


#: A face point is seen when its normal is within ~75 deg of the ray to the camera.
_FACING_COS = 0.25


def refine_icp(
    T_init: np.ndarray,
    face_m: np.ndarray,
    face_normals: np.ndarray,
    cloud_m: np.ndarray,
    s: RegistrationSettings,
    viewpoint_m: np.ndarray | None = None,
) -> np.ndarray:
    """(4, 4) ``T_frame_mri`` by robust point-to-plane ICP (Tukey kernel), coarse to fine,
    on the part of the face the camera saw from ``viewpoint_m`` (re-selected each stage)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    dst = o3d_point_cloud(cloud_m).voxel_down_sample(0.5 * s.voxel_mm * 1e-3)
    dst.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=3 * s.voxel_mm * 1e-3, max_nn=30)
    )
    T = np.asarray(T_init, dtype=np.float64)
    for d_mm in s.icp_distances_mm:
        seen = visible_face(T, face_m, face_normals, cloud_m, viewpoint_m, 2.0 * d_mm * 1e-3)
        if seen.sum() < 50:
            seen[:] = True
        src = o3d_point_cloud(face_m[seen], face_normals[seen])
        kernel = reg.TukeyLoss(k=max(s.tukey_mm, 0.5 * d_mm) * 1e-3)
        result = reg.registration_icp(
            src,
            dst,
            d_mm * 1e-3,
            T,
            reg.TransformationEstimationPointToPlane(kernel),
            reg.ICPConvergenceCriteria(1e-7, 1e-7, 60),
        )
        T = np.asarray(result.transformation)
    T = T.copy()
    T[:3, :3] = project_to_so3(T[:3, :3])
    return T
