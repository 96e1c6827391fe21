"""Markerless registration of the MRI scalp's hair-free face to a camera-side head cloud, with
its covariance and the target registration error (TRE) it predicts at a cortical target.

Steps (each a small function): the face of the MRI scalp (``head_model.face_region_mask``),
a coarse start without a human (a grid of poses that show the camera the face, each scored by
a short ICP; or FPFH features + RANSAC, open3d) or from three fiducials (nasion, LPA, RPA;
Kabsch), robust point-to-plane ICP (Tukey's kernel: hair over the hairline
and the eyes' blinks fall out of the fit), then the residuals, the fit's covariance and the
refusals (a poor, mirrored or too uncertain fit).

Frames and units: the MRI world (RAS) in metres for every transform (``T_frame_mri`` maps MRI
metres into the cloud's frame, e.g. the camera's or the tracker's head frame), the scalp and
the targets in mm as they come from the MRI. Chain for the coil:
``T_head_coil = T_head_mri @ T_mri_coil_m`` (``targets.T_mri_coil_m``).

Covariance (point-to-plane Gauss-Newton): with a small rigid motion (w, t) applied in the
cloud's frame, residual i changes by ``n_i . (w x p_i + t)``, so ``J_i = [p_i x n_i, n_i]``
and ``H = sum J_i J_i^T``; white residuals of variance ``s^2`` would give ``s^2 H^-1``. The
residuals of neighbouring depth pixels are correlated (one noise field, one surface), so the
covariance is the sandwich ``H^-1 J^T Sigma J H^-1`` with ``Sigma`` from the residuals' own
correlation with distance (``correlated_covariance``). A point ``x`` then moves by
``[-[x]_x, I] (w, t)``: its covariance and RMS error (the predicted TRE) follow. A depth
offset common to the whole face (the sensor's correlated noise, a depth correction's
residual) shifts the fit along the line of sight without any residual showing it, and a
depth error smooth over the face turns it: both come from the camera's own figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import make_transform, project_to_so3, rotation_angle_rad
from tmsbot.services.navigator.head_model import ScalpSurface, face_check, face_region_mask


class RegistrationRefusedError(ValueError):
    """A registration that must not be used: the message says why."""


class RegistrationCancelledError(RegistrationRefusedError):
    """A fit stopped by its caller (``register_face(..., cancel=...)``)."""


def _check_cancel(cancel) -> None:
    if cancel is not None and cancel():
        raise RegistrationCancelledError("registration cancelled: its cloud no longer applies")


@dataclass(frozen=True)
class RegistrationSettings:
    """Parameters of the face registration (lengths in mm).

    Attributes
    ----------
    voxel_mm : float
        Down-sampling of both clouds for features and ICP.
    feature_radius_mm : float
        FPFH radius (a nose's width).
    ransac_iterations : int
        RANSAC trials of one coarse start.
    coarse_voxels_mm : tuple of float
        Feature scales of the coarse starts tried in turn (each with its own seed).
    accept_inlier_fraction : float
        A refined start fitting this share of the seen face ends the search.
    coarse : str
        ``"grid"``: starts from the face-toward-camera grid (``coarse_view_grid``), the best
        ``grid_refined`` refined; ``"fpfh"``: FPFH + RANSAC starts (``coarse_voxels_mm``).
    grid_cone_deg, grid_cone_step_deg, grid_roll_deg : float
        The grid: anterior axis within the cone around the direction to the camera, every
        roll about it.
    grid_refined : int
        Best-scoring grid starts refined by the full ICP.
    icp_distances_mm : tuple of float
        Correspondence distances of the ICP stages, coarse to fine.
    tukey_mm : float
        Tukey kernel's width: residuals past it weigh nothing (hair is 3-10 mm out).
    inlier_mm : float
        Residual within which a face point counts as fitted (RMS and inlier fraction).
    correlation_bin_mm, correlation_max_mm : float
        Bins and reach of the residuals' correlation with distance (``residual_correlation``).
    correlation_points : int
        Points the correlated part of the covariance is summed over.
    depth_offset_mm : float
        RMS of a depth offset common to the face left by the camera's depth correction (the
        fitted Kinect v2 correction follows the wiggling to 0.13 mm), along the line of sight.
    field_sigma_mm, field_length_px : float
        The camera's depth error that is smooth over the face: its RMS and Gaussian
        correlation length in the image. Kinect v2 class (``sim.kinect_noise`` nominal: 5 % of
        the 1.3 mm axial variance, 24 px): 0.29 mm, 24 px. Without it the predicted TRE was
        0.6x the measured (tests/bench/navigator_registration.py; this field alone took the
        measured TRE from ~0.3 to ~1.0 mm).
    focal_px : float
        The camera's focal length (px), to turn angles into image distances.
    min_inlier_fraction : float
        Fewer fitted face points than this: the fit is poor.
    max_surface_rms_mm : float
        Larger RMS residual of the fitted face points: the fit is poor. The cloud is the
        mean of ~10 frames of a still head (or the tracker's fused reference): the same
        subject fits to 0.47 mm there, another library head's MRI to 1.05-1.41 mm (one frame
        alone gives ~1.1 mm: too noisy to tell subjects apart).
    """

    voxel_mm: float = 3.0
    feature_radius_mm: float = 20.0
    ransac_iterations: int = 100_000
    coarse_voxels_mm: tuple[float, ...] = (5.0, 4.0, 6.0, 5.0, 3.0, 4.0)
    accept_inlier_fraction: float = 0.85
    coarse: str = "grid"
    grid_cone_deg: float = 50.0
    grid_cone_step_deg: float = 25.0
    grid_roll_deg: float = 30.0
    grid_refined: int = 8
    icp_distances_mm: tuple[float, ...] = (15.0, 6.0, 3.0)
    tukey_mm: float = 2.5
    inlier_mm: float = 3.0
    correlation_bin_mm: float = 3.0
    correlation_max_mm: float = 60.0
    correlation_points: int = 800
    depth_offset_mm: float = 0.13
    field_sigma_mm: float = 0.29
    field_length_px: float = 24.0
    focal_px: float = 365.0
    min_inlier_fraction: float = 0.8
    max_surface_rms_mm: float = 0.9


@dataclass(frozen=True)
class Registration:
    """A registration of the MRI to a cloud's frame and what it is worth.

    Attributes
    ----------
    T_frame_mri : (4, 4)
        MRI world (RAS, metres) into the cloud's frame (metres).
    surface_rms_mm : float
        RMS point-to-plane residual of the face points within ``inlier_mm``.
    inlier_fraction : float
        Share of the face points within ``inlier_mm`` of the cloud.
    covariance : (6, 6)
        Of (rotation vector rad, translation m) applied in the cloud's frame.
    face_points : int
        MRI face points used.
    coarse : str
        How it started: ``"view_grid"``, ``"fpfh_ransac"``, ``"fiducials"`` or ``"given"``.
    """

    T_frame_mri: np.ndarray
    surface_rms_mm: float
    inlier_fraction: float
    covariance: np.ndarray
    face_points: int
    coarse: str

    def predicted_tre_mm(self, point_mri_mm: np.ndarray) -> np.ndarray:
        """RMS error (mm) the fit predicts at MRI points (k, 3) or (3,) (RAS, mm)."""
        p = np.atleast_2d(np.asarray(point_mri_mm, dtype=np.float64)) * 1e-3
        x = p @ self.T_frame_mri[:3, :3].T + self.T_frame_mri[:3, 3]
        out = np.empty(len(x))
        for k, xk in enumerate(x):
            A = np.hstack([-_skew(xk), np.eye(3)])
            out[k] = np.sqrt(max(np.trace(A @ self.covariance @ A.T), 0.0)) * 1e3
        return out if np.ndim(point_mri_mm) == 2 else out[:1]


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _cloud(points_m: np.ndarray, normals: np.ndarray | None = None):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_m, np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    return pc


def face_points_m(scalp: ScalpSurface) -> tuple[np.ndarray, np.ndarray]:
    """The MRI's hair-free face: points (n, 3) and outward normals (n, 3), MRI metres.

    Raises
    ------
    RegistrationRefusedError
        A defaced MRI or a surface too coarse to show the face (the face check's words).
    """
    check = face_check(scalp)
    if not check.has_nose:
        raise RegistrationRefusedError(f"no markerless registration: {check.usable}")
    mask = face_region_mask(scalp, check)
    return scalp.vertices_mm[mask] * 1e-3, scalp.vertex_normals[mask]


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
    src = _cloud(face_m, face_normals).voxel_down_sample(voxel)
    dst = _cloud(cloud_m).voxel_down_sample(voxel)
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
    src = _cloud(sub, sub_n)
    dst = _cloud(cloud_m).voxel_down_sample(s.voxel_mm * 1e-3)
    dst.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=3 * s.voxel_mm * 1e-3, max_nn=30)
    )
    scored = []
    for y_axis in dirs:
        _check_cancel(cancel)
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
    dst = _cloud(cloud_m).voxel_down_sample(0.5 * s.voxel_mm * 1e-3)
    dst.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=3 * s.voxel_mm * 1e-3, max_nn=30)
    )
    T = np.asarray(T_init, dtype=np.float64)
    for d_mm in s.icp_distances_mm:
        seen = visible_face(T, face_m, face_normals, cloud_m, viewpoint_m, 2.0 * d_mm * 1e-3)
        if seen.sum() < 50:
            seen[:] = True
        src = _cloud(face_m[seen], face_normals[seen])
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


def fit_statistics(
    T: np.ndarray,
    face_m: np.ndarray,
    face_normals: np.ndarray,
    cloud_m: np.ndarray,
    s: RegistrationSettings,
    viewpoint_m: np.ndarray | None = None,
) -> tuple[float, float, np.ndarray]:
    """(surface RMS mm, inlier fraction, covariance (6, 6)) of a fit (module docstring).

    Over the face points facing the viewpoint: an inlier has a cloud point within twice
    ``inlier_mm`` (the cloud's pixels are ~3 mm apart at 1 m) and a point-to-plane residual
    within ``inlier_mm``.
    """
    from scipy.spatial import cKDTree

    facing = visible_face(T, face_m, face_normals, cloud_m, viewpoint_m, np.inf)
    p = face_m[facing] @ T[:3, :3].T + T[:3, 3]
    n = face_normals[facing] @ T[:3, :3].T
    if len(p) < 6:
        return np.inf, 0.0, np.full((6, 6), np.inf)
    d, j = cKDTree(cloud_m).query(p)
    r = np.einsum("ij,ij->i", p - cloud_m[j], n)
    inlier = (d < 2.0 * s.inlier_mm * 1e-3) & (np.abs(r) < s.inlier_mm * 1e-3)
    if inlier.sum() < 6:
        return np.inf, float(inlier.mean()), np.full((6, 6), np.inf)
    rms_m = float(np.sqrt(np.mean(r[inlier] ** 2)))
    cov = correlated_covariance(p[inlier], n[inlier], r[inlier], s, viewpoint_m)
    if viewpoint_m is not None and s.depth_offset_mm > 0.0:
        # A depth offset common to the whole face is a shift along the line of sight that no
        # residual shows (every point moves along its own ray).
        view = p[inlier].mean(axis=0) - np.asarray(viewpoint_m, dtype=np.float64)
        view /= np.linalg.norm(view)
        cov[3:, 3:] += (s.depth_offset_mm * 1e-3) ** 2 * np.outer(view, view)
    return rms_m * 1e3, float(inlier.mean()), cov


def residual_correlation(
    points_m: np.ndarray, residuals_m: np.ndarray, bin_mm: float, max_mm: float, rng
) -> tuple[np.ndarray, np.ndarray]:
    """Empirical correlation of the residuals with distance: (bin edges (b + 1,) mm, rho (b,)),
    rho clipped at 0, from up to 1200 of the points (every pair)."""
    from scipy.spatial.distance import pdist

    k = min(len(points_m), 1200)
    idx = rng.choice(len(points_m), k, replace=False) if k < len(points_m) else np.arange(k)
    r = residuals_m[idx] - residuals_m[idx].mean()
    var = float(np.mean(r * r))
    d_mm = 1e3 * pdist(points_m[idx])
    i, j = np.triu_indices(k, 1)
    edges = np.arange(0.0, max_mm + bin_mm, bin_mm)
    which = np.digitize(d_mm, edges) - 1
    prod = r[i] * r[j]
    rho = np.zeros(len(edges) - 1)
    for b in range(len(rho)):
        m = which == b
        if m.any() and var > 0.0:
            rho[b] = max(float(prod[m].mean()) / var, 0.0)
    return edges, rho


def correlated_covariance(
    p: np.ndarray,
    n: np.ndarray,
    r: np.ndarray,
    s: RegistrationSettings,
    viewpoint_m: np.ndarray | None = None,
) -> np.ndarray:
    """(6, 6) covariance of the point-to-plane fit when neighbouring residuals are correlated
    (the sandwich ``H^-1 J^T Sigma J H^-1``).

    The residuals split into a smooth part, correlated over ``rho(d)`` measured from the
    residuals themselves (``residual_correlation``; rho of the first bin is the smooth part's
    share), and a white part. The smooth part's term is summed over a subsample of the points
    (a field a few mm long is the same seen through fewer points), the white part's over all.
    Neither needs a tuned figure: both come from this fit's residuals.

    What the residuals cannot show is the camera's depth error that is smooth over the whole
    face: the fit absorbs it (an offset becomes a shift, a gradient a turn). With a viewpoint,
    that field is added from the camera's own figures (``field_sigma_mm``, Gaussian
    correlation over ``field_length_px`` in the image): a depth error ``e`` along the ray
    ``u_i`` moves residual i by ``e (n_i . u_i)``.
    """
    from scipy.spatial.distance import pdist, squareform

    rng = np.random.default_rng(0)
    var = float(np.mean((r - r.mean()) ** 2))
    J = np.hstack([np.cross(p, n), n])
    H_all = J.T @ J
    edges, rho = residual_correlation(p, r, s.correlation_bin_mm, s.correlation_max_mm, rng)
    smooth = float(rho[0]) if len(rho) else 0.0
    k = min(len(p), s.correlation_points)
    idx = rng.choice(len(p), k, replace=False) if k < len(p) else np.arange(k)
    D = 1e3 * squareform(pdist(p[idx]))
    which = np.minimum(np.digitize(D, edges) - 1, len(rho))
    R = np.append(rho, 0.0)[which]
    np.fill_diagonal(R, smooth)
    Jk = J[idx]
    Hk_inv = np.linalg.pinv(Jk.T @ Jk)
    Sigma = var * R
    if viewpoint_m is not None and s.field_sigma_mm > 0.0:
        ray = p[idx] - np.asarray(viewpoint_m, dtype=np.float64)
        depth = np.linalg.norm(ray, axis=1)
        u = ray / depth[:, None]
        # Image distance (px) between points: their angle apart times the focal length.
        cosang = np.clip(u @ u.T, -1.0, 1.0)
        px = s.focal_px * np.arccos(cosang)
        g = np.einsum("ij,ij->i", n[idx], u)
        field = (s.field_sigma_mm * 1e-3) ** 2 * np.exp(-0.5 * (px / s.field_length_px) ** 2)
        Sigma = Sigma + field * np.outer(g, g)
    M = Jk.T @ Sigma @ Jk
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    M = (V * np.maximum(w, 0.0)) @ V.T
    return Hk_inv @ M @ Hk_inv + var * (1.0 - smooth) * np.linalg.pinv(H_all)


def register_face(
    scalp: ScalpSurface,
    cloud_m: np.ndarray,
    settings: RegistrationSettings | None = None,
    T_init: np.ndarray | None = None,
    fiducials_mri_mm: np.ndarray | None = None,
    fiducials_frame_m: np.ndarray | None = None,
    viewpoint_m: np.ndarray | None = (0.0, 0.0, 0.0),
    cancel=None,
) -> Registration:
    """Register the MRI scalp's face to a head cloud seen by the camera.

    Parameters
    ----------
    scalp : ScalpSurface
        The MRI head model (RAS, mm).
    cloud_m : (n, 3) array
        The camera-side head points (metres) in the frame the result maps into.
    settings : RegistrationSettings, optional
    T_init : (4, 4), optional
        A start (MRI metres into the frame): skips the coarse step.
    fiducials_mri_mm, fiducials_frame_m : (k >= 3, 3), optional
        The same landmarks (nasion, LPA, RPA) in the MRI (mm) and in the frame (m, e.g.
        touched with the coil centre in freedrive): the start by Kabsch.
    viewpoint_m : (3,), optional
        The camera's centre in the cloud's frame (the origin for a cloud in the camera frame);
        only face points facing it are fitted. None: every face point.
    cancel : callable, optional
        Asked between the coarse search's steps and the refined starts; True stops the fit
        (``RegistrationCancelledError``): its cloud no longer applies (a new head reference).

    Returns
    -------
    Registration
        Unchecked: pass it to ``check_registration`` before use.

    Raises
    ------
    RegistrationRefusedError
        A defaced or too coarse MRI without fiducials; too few cloud points.
    """
    s = RegistrationSettings() if settings is None else settings
    cloud = np.asarray(cloud_m, dtype=np.float64)
    if cloud.ndim != 2 or cloud.shape[1] != 3 or not np.all(np.isfinite(cloud)):
        raise ValueError(f"cloud_m must be a finite (n, 3), got {cloud.shape}")
    if len(cloud) < 500:
        raise RegistrationRefusedError(
            f"the head cloud has {len(cloud)} points (at least 500 wanted): is the face in view?"
        )
    if fiducials_mri_mm is not None and fiducials_frame_m is not None:
        T0 = kabsch(np.asarray(fiducials_mri_mm) * 1e-3, fiducials_frame_m)
        coarse = "fiducials"
        try:
            face, normals = face_points_m(scalp)
        except RegistrationRefusedError:
            # Defaced: refine on the forehead the defacing left (the face check's advice).
            mask = scalp.vertex_normals[:, 1] > 0.5
            face, normals = scalp.vertices_mm[mask] * 1e-3, scalp.vertex_normals[mask]
    else:
        face, normals = face_points_m(scalp)
        if T_init is not None:
            T0, coarse = np.asarray(T_init, dtype=np.float64), "given"
        else:
            T0, coarse = None, "fpfh_ransac"
    vp = None if viewpoint_m is None else np.asarray(viewpoint_m, dtype=np.float64)
    if T0 is not None:
        T = refine_icp(T0, face, normals, cloud, s, vp)
        rms, frac, cov = fit_statistics(T, face, normals, cloud, s, vp)
        return Registration(T, rms, frac, cov, len(face), coarse)
    # RANSAC on a nearly symmetric face lands in a wrong basin now and then: several starts
    # (feature scales and seeds), each refined, the one fitting most of the face kept; a
    # start that shows the camera the back of the head is dropped.
    best = None
    starts = (
        coarse_fpfh_ransac(face, normals, cloud, s, voxel_mm, seed=k)
        for k, voxel_mm in enumerate(s.coarse_voxels_mm)
    )
    if vp is not None and s.coarse == "grid":
        grid = coarse_view_grid(scalp, face, normals, cloud, s, vp, cancel)
        starts, coarse = iter(grid[: s.grid_refined]), "view_grid"
    for T0 in starts:
        _check_cancel(cancel)
        if not faces_viewpoint(T0, vp, face):
            continue
        T = refine_icp(T0, face, normals, cloud, s, vp)
        stats = fit_statistics(T, face, normals, cloud, s, vp)
        if faces_viewpoint(T, vp, face) and (best is None or stats[1] > best[1][1]):
            best = (T, stats)
        if best is not None and best[1][1] >= s.accept_inlier_fraction:
            break
    if best is None:
        raise RegistrationRefusedError(
            "no coarse start shows the camera the face: is the face in view (not the back of "
            "the head)? register from fiducials instead"
        )
    T, (rms, frac, cov) = best
    return Registration(T, rms, frac, cov, len(face), coarse)
    return Registration(T, rms, frac, cov, len(face), coarse)


def check_registration(
    reg: Registration,
    targets_mri_mm: np.ndarray,
    max_tre_mm: float = 2.0,
    settings: RegistrationSettings | None = None,
    R_frame_ras_expected: np.ndarray | None = None,
    max_axes_deg: float = 45.0,
) -> np.ndarray:
    """Refuse a poor, mirrored or too uncertain registration; the predicted TRE (mm) at each
    target otherwise.

    Parameters
    ----------
    reg : Registration
    targets_mri_mm : (k, 3) or (3,)
        Where the error matters (the cortical targets), MRI RAS mm.
    max_tre_mm : float
        Largest predicted TRE accepted (the requested tolerance).
    R_frame_ras_expected : (3, 3), optional
        The MRI's RAS axes as the set-up expects them in the frame (the patient faces the
        camera, head up): a fit more than ``max_axes_deg`` from it is mirrored or turned
        (the face's near-symmetry lets ICP fit it upside down or the wrong way round).

    Raises
    ------
    RegistrationRefusedError
        With the reason: poor (RMS, inliers), turned or mirrored, too uncertain.
    """
    s = RegistrationSettings() if settings is None else settings
    if not np.isfinite(reg.surface_rms_mm) or reg.inlier_fraction < s.min_inlier_fraction:
        raise RegistrationRefusedError(
            f"poor registration: only {100 * reg.inlier_fraction:.0f} % of the face within "
            f"{s.inlier_mm:g} mm (at least {100 * s.min_inlier_fraction:.0f} % wanted): the face "
            "covered (hair, a cap), out of view, or another subject's MRI"
        )
    if reg.surface_rms_mm > s.max_surface_rms_mm:
        raise RegistrationRefusedError(
            f"poor registration: the face's RMS residual is {reg.surface_rms_mm:.2f} mm (at "
            f"most {s.max_surface_rms_mm:g}): another subject's MRI, a changed face, or hair "
            "over the forehead"
        )
    if R_frame_ras_expected is not None:
        angle = float(
            np.degrees(rotation_angle_rad(reg.T_frame_mri[:3, :3] @ R_frame_ras_expected.T))
        )
        if angle > max_axes_deg:
            raise RegistrationRefusedError(
                f"mirrored or turned registration: the MRI's axes are {angle:.0f} deg from "
                f"where the set-up puts them (at most {max_axes_deg:g}): the fit found the face "
                "upside down or the MRI's left/right is flipped"
            )
    tre = reg.predicted_tre_mm(np.atleast_2d(targets_mri_mm))
    if np.any(tre > max_tre_mm):
        raise RegistrationRefusedError(
            f"registration too uncertain: predicted TRE {tre.max():.2f} mm at the target (at "
            f"most {max_tre_mm:g} mm requested): too little of the face in view"
        )
    return tre


def T_head_mri(T_head_frame: np.ndarray, reg: Registration) -> np.ndarray:
    """(4, 4) the MRI in the tracker's head frame from a registration made in another frame
    (e.g. the camera's): ``T_head_frame @ T_frame_mri``."""
    return np.asarray(T_head_frame, dtype=np.float64) @ reg.T_frame_mri


__all__ = [
    "Registration",
    "RegistrationCancelledError",
    "RegistrationRefusedError",
    "RegistrationSettings",
    "T_head_mri",
    "check_registration",
    "face_points_m",
    "kabsch",
    "register_face",
]
