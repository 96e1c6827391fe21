"""A synthetic T1-weighted MRI of a head-library head, with a known pose of the MRI in the head
frame: the ground truth of the navigator's MRI import and registration.

The volume is what a T1 shows of a head at this scale: bright scalp and fat (the outer 5 mm),
dark skull, grey brain, air ~0, partial volume at the skin (intensity from the signed distance
to the surface, so marching cubes recovers it to a fraction of a voxel) and Gaussian noise. The
voxel grid is oblique (a few degrees about each axis) and radiological (x flipped, LAS-like,
det < 0), as scanners write them, so an importer that ignores the affine fails.

Frames: H is the simulator's head frame (metres, +x nose, +y left, +z up); MRI is the T1's
world (RAS: +x right, +y anterior, +z superior), in metres for ``T_head_mri`` and in mm for
the affine and the surfaces (``p_H = T_head_mri @ (p_ras_mm / 1000)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tmsbot.schemas.geometry import invert, make_transform
from tmsbot.sim.head_library import HeadShape, head_shape

#: RAS axes in H: RAS x (right) = -H y, RAS y (anterior) = H x, RAS z = H z.
R_RAS_HEAD = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def default_T_mri_head() -> np.ndarray:
    """The head in the scanner: RAS axes, tilted 6 deg chin-down and 3 deg about z, its centre
    at (4, 18, 25) mm of the scanner's world (metres)."""
    R = Rotation.from_euler("xz", [6.0, 3.0], degrees=True).as_matrix() @ R_RAS_HEAD
    return make_transform(R, np.array([0.004, 0.018, 0.025]))


@dataclass
class T1Phantom:
    """A synthetic T1 and its truth.

    Attributes
    ----------
    data : (I, J, K) int16
        Intensities (air ~0, scalp ~1000).
    affine : (4, 4) float64
        Voxel (i, j, k) to RAS world (mm).
    T_head_mri : (4, 4) float64
        MRI world (RAS, metres) into the head frame H (metres): the registration's truth.
    head : HeadShape
        The head it was made from (H, metres).
    defaced : bool
        The face (nose, mouth, cheeks, eyes and brow ridges) was removed, as defacing tools
        (pydeface, mri_deface) do; the forehead above the brows is kept.
    """

    data: np.ndarray
    affine: np.ndarray
    T_head_mri: np.ndarray
    head: HeadShape
    defaced: bool

    def surface_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """The head's exact surface in MRI world (RAS, mm): (vertices (n, 3), triangles)."""
        return head_in_mri_mm(self.head, self.T_head_mri), self.head.triangles

    def save(self, path: str | Path) -> Path:
        """Write the volume as NIfTI-1 (``.nii`` or ``.nii.gz``), sform = qform = the affine."""
        import nibabel as nib

        img = nib.Nifti1Image(self.data, self.affine)
        img.header.set_xyzt_units("mm", "sec")
        img.set_sform(self.affine, code=1)
        img.set_qform(self.affine, code=1)
        path = Path(path)
        nib.save(img, str(path))
        return path


def head_in_mri_mm(head: HeadShape, T_head_mri: np.ndarray) -> np.ndarray:
    """(n, 3) vertices of ``head`` in MRI world (RAS, mm)."""
    T_mri_head = invert(T_head_mri)
    return 1000.0 * (head.vertices @ T_mri_head[:3, :3].T + T_mri_head[:3, 3])


def _face_cut(p_head_m: np.ndarray, head: HeadShape) -> np.ndarray:
    """(n,) bool: points of the face a defacing tool removes (in front of the eyes' plane, up
    to and with the brow ridges), head frame metres."""
    front = head.vertices[:, 0].max()
    return (p_head_m[:, 0] > front - 0.045) & (p_head_m[:, 2] < 0.038)


def t1_phantom(
    name: str = "average",
    seed: int = 0,
    voxel_mm: float = 2.0,
    noise: float = 0.03,
    deface: bool = False,
    T_mri_head: np.ndarray | None = None,
    oblique_deg: tuple[float, float, float] = (4.0, -3.0, 5.0),
) -> T1Phantom:
    """A synthetic T1 of library head ``name`` (``sim.head_library``).

    Parameters
    ----------
    name, seed : str, int
        The head (``head_shape(name, seed)``).
    voxel_mm : float
        Isotropic voxel size (mm); 2 mm keeps a head at ~130 x 110 x 150 voxels.
    noise : float
        Gaussian noise, a fraction of the scalp's intensity.
    deface : bool
        Remove the face up to the brows (``T1Phantom.defaced``).
    T_mri_head : (4, 4), optional
        The head in the scanner's world (metres); default ``default_T_mri_head()``.
    oblique_deg : (3,) float
        Rotation of the voxel grid against the world axes (deg, xyz).

    Returns
    -------
    T1Phantom
    """
    head = head_shape(name, seed)
    T_mri_head = default_T_mri_head() if T_mri_head is None else np.asarray(T_mri_head, float)
    T_head_mri = invert(T_mri_head)
    v_mm = head_in_mri_mm(head, T_head_mri)
    # Voxel axes: oblique, x flipped (radiological), centred on the head with a 12 mm margin.
    R_grid = Rotation.from_euler("xyz", oblique_deg, degrees=True).as_matrix() @ np.diag(
        [-1.0, 1.0, 1.0]
    )
    centre = 0.5 * (v_mm.min(axis=0) + v_mm.max(axis=0))
    local = (v_mm - centre) @ R_grid  # coordinates along the grid's axes (mm)
    half = np.abs(local).max(axis=0) + 12.0
    shape = tuple(int(np.ceil(2.0 * h / voxel_mm)) + 1 for h in half)
    affine = np.eye(4)
    affine[:3, :3] = R_grid * voxel_mm
    affine[:3, 3] = centre - R_grid @ half
    ijk = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
    world_mm = ijk @ affine[:3, :3].T + affine[:3, 3]
    p_head_m = (world_mm / 1000.0) @ T_head_mri[:3, :3].T + T_head_mri[:3, 3]
    depth = _depth_mm(head, p_head_m, shape, voxel_mm)
    # Tissue by depth: scalp and fat bright, skull dark, brain grey; partial volume at the skin.
    tissue = np.where(depth < 5.0, 1.0, np.where(depth < 11.0, 0.15, 0.6))
    skin = np.clip(0.5 + depth / voxel_mm, 0.0, 1.0)
    value = np.where(depth > 0.5 * voxel_mm, tissue, skin)
    if deface:
        value[_face_cut(p_head_m, head)] = 0.0
    rng = np.random.default_rng([seed, 1729])
    value = value + noise * rng.standard_normal(value.shape)
    data = np.clip(np.round(1000.0 * value), -32768, 32767).astype(np.int16).reshape(shape)
    return T1Phantom(data, affine, T_head_mri, head, bool(deface))


def _depth_mm(head: HeadShape, p_head_m: np.ndarray, shape: tuple[int, ...], voxel_mm: float):
    """(n,) depth below the skin (mm, negative outside) of the voxel centres ``p_head_m``:
    the exact distance to the mesh within two voxels of the skin (where partial volume makes
    the image), the voxel distance transform deeper in (the tissue layers only).

    Inside/outside comes from the head's star-shaped radius (``sim.head_model``), exact and
    fast; the exact distance costs ~1 s a million points, so it is spent on the band only.
    """
    import open3d as o3d
    from scipy import ndimage

    from tmsbot.sim.head_model import _radius

    r = np.linalg.norm(p_head_m, axis=1)
    dirs = p_head_m / np.maximum(r, 1e-12)[:, None]
    if head.params is None:
        raise ValueError("the phantom needs a library head (its analytic radius)")
    inside = (r < _radius(dirs, head.params)).reshape(shape)
    depth = voxel_mm * (
        ndimage.distance_transform_edt(inside) - ndimage.distance_transform_edt(~inside)
    )
    band = (np.abs(depth) < 2.5 * voxel_mm).ravel()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(head.vertices.astype(np.float32)),
        o3d.core.Tensor(head.triangles.astype(np.uint32)),
    )
    sd = scene.compute_signed_distance(
        o3d.core.Tensor(p_head_m[band].astype(np.float32)), nthreads=1
    ).numpy()
    depth = depth.ravel()
    depth[band] = -1000.0 * sd.astype(np.float64)
    return depth
