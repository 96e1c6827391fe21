"""Register a cropped head cloud to the reference model: robust point-to-plane ICP (pose only).

Two back ends, both always to the reference (never frame to frame), so there is no drift:

- ``"projective"`` (default, numpy only): the reference is an organised, noise-averaged depth
  image seen from the reference camera. Each live point, mapped into H_track, is projected into
  that image and paired with the bilinearly interpolated reference surface point at the same
  pixel (projective data association, as in KinectFusion, Newcombe et al. 2011); the
  point-to-plane residual is Tukey-weighted and one Gauss-Newton step solves the 6x6 normal
  equations. Association is O(1) per point, so an iteration over ~5k points costs ~0.2 ms.
- ``"open3d"``: ``o3d.pipelines.registration.registration_icp`` point-to-plane with a
  ``TukeyLoss`` kernel against the flat reference cloud (k-d tree association). Kept for
  comparison (its k-d tree pairs, no per-pixel weights); measured as the ``ours_open3d`` row of
  tests/bench/head_tracking.py, against the same frames and the same (fused) reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import check_transform, invert

from .reference import ReferenceModel


@dataclass(frozen=True)
class RegisterSettings:
    """ICP parameters; lengths in metres.

    Attributes
    ----------
    max_corr_m : float
        Pairs farther apart than this are ignored.
    tukey_k_m : float
        Tukey biweight scale of the point-to-plane residual (~3 sigma of the live noise).
    max_iterations : int
        Gauss-Newton iterations at most. 8: on the harsh Kinect v2 profile a frame took 9
        iterations (median) and up to 20 to meet ``tol_m``, for nothing measurable (frames and
        scoring of tests/bench/head_tracking.py, tuned split, harsh, turn / sudden turns /
        smooth random: 1.187 mm / 0.963 deg RMS with 20,
        1.195 / 0.962 with 8; nominal identical) and 5.7 against 4.3 ms CPU a frame.
    tol_m : float
        Stop when an update moves the reference radius by less than this (50 um: a quarter
        of the tracking noise; 10 um took 1.5 ms more a frame for the same accuracy).
    inlier_m : float
        Pairs within this distance count for ``fitness`` and ``inlier_rmse_m``.
    backend : str
        ``"projective"`` or ``"open3d"``.
    extend_px : int
        The reference surface is extended this many pixels past its border along its tangent
        planes (each empty pixel within that distance takes the depth at which its ray meets
        the nearest surface pixel's tangent plane, and that pixel's normal and weight).
        Projective association pairs a live point only with the surface on its own reference
        ray, so without it the live points just past the border (surface turned into view, the
        eroded rim, where the lever for rotation is longest) had no partner, while a k-d tree
        pairs them with the border's tangent planes (within ``max_corr_m``). 0 turns it off.
    extend_max_step_m : float
        An extended pixel whose depth differs from its surface pixel's by more than this (a
        grazing tangent plane) stays empty.
    extend_max_below_m : float
        Nor is the border extended more than this below the H_track origin (along the
        reference camera's down axis; fusion's ``lower_face_below_m``): the jaw and chin move
        against the skull, and their extended border paired the talking jaw's live points
        (the jaw test, tests/services/head_tracker/test_fusion.py, moved the skull 0.26 mm).
    """

    max_corr_m: float = 0.012
    tukey_k_m: float = 0.005
    max_iterations: int = 8
    tol_m: float = 5e-5
    inlier_m: float = 0.005
    backend: str = "projective"
    extend_px: int = 2
    extend_max_step_m: float = 0.003
    extend_max_below_m: float = 0.02

    def __post_init__(self) -> None:
        if self.backend not in ("projective", "open3d"):
            raise ValueError(f"backend must be 'projective' or 'open3d', got {self.backend!r}")
        if min(self.max_corr_m, self.tukey_k_m, self.inlier_m) <= 0 or self.max_iterations < 1:
            raise ValueError("ICP distances must be > 0 and max_iterations >= 1")
        if self.extend_px < 0 or self.extend_max_step_m <= 0:
            raise ValueError(
                f"need extend_px >= 0 and extend_max_step_m > 0, got {self.extend_px}, "
                f"{self.extend_max_step_m}"
            )


@dataclass(frozen=True)
class Registration:
    """Result of one registration.

    Attributes
    ----------
    T_cam_head : (4, 4) float64
        Pose of H_track in the camera.
    fitness : float
        Fraction of live points paired within ``inlier_m`` of the reference surface.
    inlier_rmse_m : float
        RMS point-to-plane residual of those pairs, metres.
    iterations : int
        Iterations run.
    n_points : int
        Live points given.
    cov_head : (6, 6) float64 or None
        Covariance of the pose's error as a left perturbation ``(omega (rad), t (m))`` of
        ``T_head_cam`` in H_track axes (the Gauss-Newton step's parameters):
        ``sigma^2 H^-1`` of the last iteration's weighted normal equations, sigma^2 the
        weighted residual variance. White-noise only: it does not know the sensor's correlated
        errors, so a user scales it. None for the open3d back end.
    """

    T_cam_head: np.ndarray
    fitness: float
    inlier_rmse_m: float
    iterations: int
    n_points: int
    cov_head: np.ndarray | None = None


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """(4, 4) transform of a twist ``xi = (omega (rad), t (m))`` (rotation by Rodrigues)."""
    w, t = xi[:3], xi[3:]
    theta = float(np.linalg.norm(w))
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if theta < 1e-12:
        R = np.eye(3) + K
    else:
        R = np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * (K @ K)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


class HeadRegistrar:
    """Registers live camera-frame clouds to one ReferenceModel.

    Parameters
    ----------
    reference : ReferenceModel
    settings : RegisterSettings, optional
    """

    def __init__(self, reference: ReferenceModel, settings: RegisterSettings | None = None):
        self.ref = reference
        self.s = settings or RegisterSettings()
        fx, fy, cx, cy = reference.intrinsics
        self._k = (fx, fy, cx, cy)
        self._c0 = reference.T_cam_head0[:3, 3].copy()
        self._u0 = reference.origin_px[0] - 1
        self._v0 = reference.origin_px[1] - 1
        self.set_surface(reference.depth_grid_m, reference.normal_grid)

    def set_surface(
        self,
        depth_grid_m: np.ndarray,
        normal_grid: np.ndarray,
        weight_grid: np.ndarray | None = None,
    ) -> None:
        """Register to this surface from now on (a fused reference's), on the reference's grid.

        Parameters
        ----------
        depth_grid_m : (h, w) float64
            Depth along the reference camera's pixel rays, metres, 0 where no surface; the
            grid, origin and intrinsics are the initial reference's.
        normal_grid : (h, w, 3) float64
            Unit normals on the same grid.
        weight_grid : (h, w) float64, optional
            Per-pixel weight in [0, 1] multiplying the robust weight (non-rigid regions low).
        """
        z = np.asarray(depth_grid_m, dtype=np.float64)
        h, w = z.shape
        if normal_grid.shape != (h, w, 3):
            raise ValueError(f"normal_grid must be {(h, w, 3)}, got {normal_grid.shape}")
        if self.s.extend_px > 0:
            z, normal_grid, weight_grid = self._extended(z, normal_grid, weight_grid)
        # Pad by one pixel of zeros so bilinear lookups never index outside.
        self._z = np.zeros((h + 2, w + 2))
        self._z[1:-1, 1:-1] = z
        self._n = np.zeros((h + 2, w + 2, 3))
        self._n[1:-1, 1:-1] = normal_grid
        self._nf = self._n.reshape(-1, 3)
        wg = np.zeros((h + 2, w + 2))
        wg[1:-1, 1:-1] = 1.0 if weight_grid is None else weight_grid
        self._wf = None if weight_grid is None else wg.ravel()
        # Per cell (pixel i and its right, lower and lower-right neighbours): bilinear
        # coefficients (z00, z01 - z00, z10 - z00, z11 - z10 - z01 + z00) and whether all four
        # are measured, so a lookup is one gather instead of four.
        z00, z01 = self._z[:-1, :-1], self._z[:-1, 1:]
        z10, z11 = self._z[1:, :-1], self._z[1:, 1:]
        coeff = np.zeros((h + 2, w + 2, 4))
        coeff[:-1, :-1] = np.stack([z00, z01 - z00, z10 - z00, z11 - z10 - z01 + z00], axis=-1)
        full = np.zeros((h + 2, w + 2), dtype=bool)
        full[:-1, :-1] = (z00 > 0) & (z01 > 0) & (z10 > 0) & (z11 > 0)
        self._coeff = coeff.reshape(-1, 4)
        self._full = full.ravel()
        self._o3d_target = None

    def _extended(self, z: np.ndarray, normals: np.ndarray, weights: np.ndarray | None):
        """(depth, normals, weights) with the surface extended along its tangent planes by
        ``extend_px`` pixels (see RegisterSettings.extend_px); inputs (h, w), (h, w, 3) and
        (h, w) or None."""
        from scipy.ndimage import distance_transform_edt

        valid = z > 0
        if not valid.any():
            return z, normals, weights
        dist, (iy, ix) = distance_transform_edt(~valid, return_indices=True)
        ext = (~valid) & (dist <= self.s.extend_px)
        if not ext.any():
            return z, normals, weights
        fx, fy, cx, cy = self._k
        u0, v0 = self.ref.origin_px
        vv, uu = np.nonzero(ext)
        ny, nx = iy[vv, uu], ix[vv, uu]
        ray = np.stack([(uu + u0 - cx) / fx, (vv + v0 - cy) / fy, np.ones(uu.size)], axis=1)
        ray_nb = np.stack([(nx + u0 - cx) / fx, (ny + v0 - cy) / fy, np.ones(nx.size)], axis=1)
        z_nb = z[ny, nx]
        n = normals[ny, nx]
        den = np.einsum("ij,ij->i", n, ray)
        num = np.einsum("ij,ij->i", n, ray_nb * z_nb[:, None])
        z_new = np.where(den < -1e-3, num / np.where(den < -1e-3, den, -1.0), 0.0)
        ok = (z_new > 0) & (np.abs(z_new - z_nb) <= self.s.extend_max_step_m)
        ok &= ray[:, 1] * z_new - self._c0[1] <= self.s.extend_max_below_m
        z, normals = z.copy(), normals.copy()
        z[vv[ok], uu[ok]] = z_new[ok]
        normals[vv[ok], uu[ok]] = n[ok]
        if weights is not None:
            weights = np.array(weights, dtype=np.float64)
            weights[vv[ok], uu[ok]] = weights[ny[ok], nx[ok]]
        return z, normals, weights

    # ------------------------------------------------------------------ projective back end
    def _associate(self, q_head: np.ndarray):
        """Pairs of points ``q_head`` (n, 3) with the reference surface.

        Returns the indices of the paired points, their offsets ``q - r`` (m, H_track axes) from
        the paired reference point r, the reference normals there and the per-pixel weights
        (None when the surface has none). Because r is taken on
        the reference ray through q's own projection, ``q - r = q_cam0 * (1 - z_r / z_q)``.
        """
        fx, fy, cx, cy = self._k
        q = q_head + self._c0  # reference-camera coordinates (H_track axes = camera axes)
        z = q[:, 2]
        ok = z > 1e-3
        inv_z = 1.0 / np.where(ok, z, 1.0)
        u = (fx * q[:, 0]) * inv_z + (cx - self._u0)
        v = (fy * q[:, 1]) * inv_z + (cy - self._v0)
        h, w = self._z.shape
        ok &= (u >= 0) & (v >= 0) & (u < w - 1) & (v < h - 1)
        idx = np.flatnonzero(ok)
        u, v = u[idx], v[idx]
        iu, iv = u.astype(np.intp), v.astype(np.intp)
        i = iv * w + iu
        full = self._full[i]
        idx, i = idx[full], i[full]
        au, av = u[full] - iu[full], v[full] - iv[full]
        # np.take, not fancy indexing: on (n, k) rows it is 5x faster (3 vs 20 us here), and
        # an iteration is mostly such gathers on ~3k points.
        c = np.take(self._coeff, i, axis=0)
        zr = c[:, 0] + au * c[:, 1] + av * (c[:, 2] + au * c[:, 3])
        # Nearest-pixel normal: it varies slowly, interpolation buys nothing measurable.
        inear = i + (av > 0.5) * w + (au > 0.5)
        d = np.take(q, idx, axis=0) * (1.0 - zr * np.take(inv_z, idx))[:, None]
        wgt = None if self._wf is None else np.take(self._wf, inear)
        return idx, d, np.take(self._nf, inear, axis=0), wgt

    def _register_projective(self, p_cam, T_head_cam, max_corr, tukey_k, max_iterations):
        """Gauss-Newton point-to-plane ICP; (T_head_cam, iterations, covariance, quality).

        ``quality`` is ``(fitness, rmse)`` of the last association when the loop converged (the
        pose then moved less than ``tol_m`` since, so :meth:`_quality` would pair the same
        points: one association, a fifth of a frame's registration, saved), else None.
        """
        R, t = T_head_cam[:3, :3], T_head_cam[:3, 3]
        it = 0
        cov = None
        quality = None
        inlier2 = self.s.inlier_m * self.s.inlier_m
        for it in range(1, max_iterations + 1):  # noqa: B007 (returned)
            q = p_cam @ R.T + t
            idx, d, n, pw = self._associate(q)
            d2 = np.einsum("ij,ij->i", d, d)
            close = np.flatnonzero(d2 < max_corr * max_corr)
            qi = np.take(q, np.take(idx, close), axis=0)
            n, d = np.take(n, close, axis=0), np.take(d, close, axis=0)
            if qi.shape[0] < 6:
                break
            e = np.einsum("ij,ij->i", d, n)
            wgt = np.clip(1.0 - (e / tukey_k) ** 2, 0.0, None) ** 2
            if pw is not None:
                wgt *= np.take(pw, close)
            J = np.empty((qi.shape[0], 6))
            J[:, 0] = qi[:, 1] * n[:, 2] - qi[:, 2] * n[:, 1]
            J[:, 1] = qi[:, 2] * n[:, 0] - qi[:, 0] * n[:, 2]
            J[:, 2] = qi[:, 0] * n[:, 1] - qi[:, 1] * n[:, 0]
            J[:, 3:] = n
            Jw = J * wgt[:, None]
            H = Jw.T @ J
            g = Jw.T @ e
            try:
                H_inv = np.linalg.inv(H + 1e-12 * np.eye(6))
            except np.linalg.LinAlgError:
                break
            xi = -H_inv @ g
            sw = float(wgt.sum())
            if sw > 0.0:
                # The (weighted) Gauss-Newton covariance; Jw.T @ J counts each point once.
                cov = H_inv * (float(wgt @ (e * e)) / sw)
            dT = se3_exp(xi)
            R = dT[:3, :3] @ R
            t = dT[:3, :3] @ t + dT[:3, 3]
            step = np.linalg.norm(xi[3:]) + np.linalg.norm(xi[:3]) * self.ref.radius_m
            if step < self.s.tol_m:
                inl = np.take(d2, close) < inlier2
                if self.s.inlier_m <= max_corr and inl.any():  # every inlier is in `close`
                    e_in = e[inl]
                    quality = (
                        float(np.count_nonzero(inl) / max(1, p_cam.shape[0])),
                        float(np.sqrt(np.mean(e_in * e_in))),
                    )
                break
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        return T, it, cov, quality

    def _quality(self, p_cam: np.ndarray, T_head_cam: np.ndarray) -> tuple[float, float]:
        q = p_cam @ T_head_cam[:3, :3].T + T_head_cam[:3, 3]
        idx, d, n, _ = self._associate(q)
        inl = np.flatnonzero(np.einsum("ij,ij->i", d, d) < self.s.inlier_m**2)
        if inl.size == 0:
            return 0.0, float("inf")
        e = np.einsum("ij,ij->i", np.take(d, inl, axis=0), np.take(n, inl, axis=0))
        return float(inl.size / max(1, p_cam.shape[0])), float(np.sqrt(np.mean(e * e)))

    # ------------------------------------------------------------------ open3d back end
    def _register_open3d(self, p_cam, T_head_cam, max_corr, tukey_k, max_iterations):
        import open3d as o3d

        reg = o3d.pipelines.registration
        if self._o3d_target is None:
            # The current surface (the fused one once set), as a flat cloud with its normals.
            keep = self._z > 0
            fx, fy, cx, cy = self._k
            h, w = self._z.shape
            u = (np.arange(w) + self._u0 - cx) / fx
            v = (np.arange(h) + self._v0 - cy) / fy
            zk = self._z[keep]
            uu, vv = np.broadcast_to(u[None, :], (h, w)), np.broadcast_to(v[:, None], (h, w))
            pts = np.stack([uu[keep] * zk, vv[keep] * zk, zk], axis=1)
            tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts - self._c0))
            tgt.normals = o3d.utility.Vector3dVector(self._n[keep])
            self._o3d_target = tgt
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p_cam.astype(np.float64)))
        res = reg.registration_icp(
            src,
            self._o3d_target,
            max_corr,
            T_head_cam,
            reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=tukey_k)),
            reg.ICPConvergenceCriteria(1e-7, 1e-7, max_iterations),
        )
        return np.asarray(res.transformation).copy(), -1

    # ------------------------------------------------------------------ public
    def register(
        self,
        points_cam: np.ndarray,
        T_cam_head_init: np.ndarray,
        max_corr_m: float | None = None,
        tukey_k_m: float | None = None,
        max_iterations: int | None = None,
    ) -> Registration:
        """Refine the pose of H_track in the camera from an initial guess.

        Parameters
        ----------
        points_cam : (n, 3) float
            Live head points, camera frame, metres.
        T_cam_head_init : (4, 4) float64
            Initial guess (e.g. constant-velocity prediction).
        max_corr_m, tukey_k_m, max_iterations : optional
            Override the settings (wider for re-initialisation).

        Returns
        -------
        Registration
            ``iterations`` is -1 for the open3d back end (it does not report them).

        Raises
        ------
        ValueError
            When ``points_cam`` is not (n, 3) or the transform is not rigid.
        """
        p = np.asarray(points_cam, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points_cam must be (n, 3), got {p.shape}")
        T0 = invert(check_transform(T_cam_head_init, "T_cam_head_init"))
        mc = self.s.max_corr_m if max_corr_m is None else max_corr_m
        tk = self.s.tukey_k_m if tukey_k_m is None else tukey_k_m
        mi = self.s.max_iterations if max_iterations is None else max_iterations
        if p.shape[0] < 6:
            return Registration(invert(T0), 0.0, float("inf"), 0, p.shape[0])
        cov = quality = None
        if self.s.backend == "open3d":
            T_head_cam, it = self._register_open3d(p, T0, mc, tk, mi)
        else:
            T_head_cam, it, cov, quality = self._register_projective(p, T0, mc, tk, mi)
        fitness, rmse = self._quality(p, T_head_cam) if quality is None else quality
        return Registration(invert(T_head_cam), fitness, rmse, it, p.shape[0], cov)
