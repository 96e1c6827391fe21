"""The face registration's vocabulary: its settings, its result (with the TRE it predicts)
and its refusals, shared by the steps (``coarse``, ``refine``, ``fit_covariance``) and their
callers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class RegistrationRefusedError(ValueError):
    """A registration that must not be used: the message says why."""


class RegistrationCancelledError(RegistrationRefusedError):
    """A fit stopped by its caller (``register_face(..., cancel=...)``)."""


def check_cancel(cancel) -> None:
    """Raise :class:`RegistrationCancelledError` when ``cancel`` (a callable or None) says so."""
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
