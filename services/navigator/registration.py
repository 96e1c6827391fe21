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

The steps: ``coarse`` (the starts), ``refine`` (the ICP), ``fit_covariance`` (the residuals,
the covariance and what it predicts); the settings, the result and the refusals in
``registration_types``.
"""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import rotation_angle_rad
from tmsbot.services.navigator.coarse import (
    coarse_fpfh_ransac,
    coarse_view_grid,
    faces_viewpoint,
    kabsch,
)
from tmsbot.services.navigator.fit_covariance import fit_statistics
from tmsbot.services.navigator.head_model import ScalpSurface, face_check, face_region_mask
from tmsbot.services.navigator.refine import refine_icp
from tmsbot.services.navigator.registration_types import (
    Registration,
    RegistrationRefusedError,
    RegistrationSettings,
    check_cancel,
)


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
        check_cancel(cancel)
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
    "T_head_mri",
    "check_registration",
    "face_points_m",
    "register_face",
]
