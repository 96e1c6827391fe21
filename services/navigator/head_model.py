"""The patient's scalp surface in the T1's world coordinates (RAS, mm), from arrays: a T1 volume
by threshold, largest component and marching cubes, and the check of the face a markerless
registration needs (nose, brows, forehead) that tells a defaced MRI apart.

Pure: arrays in, arrays and dataclasses out; the readers of files live in ``head_files``.
RAS: +x toward the patient's right, +y anterior, +z superior (nibabel's world convention).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Half-width (mm) of the midline band the nose tip is sought in, and half-height (mm) of the
#: band beside it the tip is compared with.
_MIDLINE_MM = 15.0
_BAND_MM = 3.0
#: The band beside the nose tip (mm from the midline) it is compared with.
_BESIDE_NOSE_MM = (15.0, 20.0)
#: A nose tip stands at least this far (mm) ahead of the face 15-20 mm beside it.
NOSE_MIN_PROTRUSION_MM = 7.5
#: Coarsest surface (median edge, mm) the face check judges: a nose is ~30 mm wide.
MAX_EDGE_MM = 8.0


@dataclass
class ScalpSurface:
    """A closed or open triangle surface of the scalp.

    Attributes
    ----------
    vertices_mm : (n, 3) float64
        Vertices in the T1's world coordinates (RAS, mm).
    triangles : (m, 3) int64
        Vertex indices, counter-clockwise seen from outside where the surface is closed.
    source : str
        Where it came from (a file name and its kind), for the log and the plan.
    """

    vertices_mm: np.ndarray
    triangles: np.ndarray
    source: str = ""
    _normals: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices_mm, dtype=np.float64)
        f = np.asarray(self.triangles, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise ValueError(f"vertices_mm must be (n >= 4, 3), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("vertices_mm must be finite")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
            raise ValueError(f"triangles must be (m >= 4, 3), got {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"triangles index vertices 0..{len(v) - 1}, got {f.min()}..{f.max()}")
        self.vertices_mm, self.triangles = v, f

    @property
    def centre_mm(self) -> np.ndarray:
        """(3,) centre of the bounding box (mm, RAS)."""
        return 0.5 * (self.vertices_mm.min(axis=0) + self.vertices_mm.max(axis=0))

    @property
    def extent_mm(self) -> np.ndarray:
        """(3,) bounding-box size (mm): left-right, posterior-anterior, inferior-superior."""
        return self.vertices_mm.max(axis=0) - self.vertices_mm.min(axis=0)

    @property
    def vertex_normals(self) -> np.ndarray:
        """(n, 3) unit outward normals (area-weighted mean of the adjacent triangles')."""
        if self._normals is None:
            self._normals = vertex_normals(self.vertices_mm, self.triangles)
        return self._normals

    def nearest(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest surface vertex of each point: (indices (k,), distances (k,) mm)."""
        from scipy.spatial import cKDTree

        p = np.atleast_2d(np.asarray(points_mm, dtype=np.float64))
        d, i = cKDTree(self.vertices_mm).query(p)
        return i, d


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (n, 3), unit length, of a triangle mesh."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(triangles)
    n_face = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    acc = np.zeros_like(v)
    for k in range(3):
        np.add.at(acc, f[:, k], n_face)
    return acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-12)


def signed_volume_mm3(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Signed enclosed volume (mm^3): positive when the triangles wind counter-clockwise seen
    from outside (divergence theorem; meaningful for closed surfaces)."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(triangles)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def outward(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """The triangles, reversed if they wind inward (negative signed volume)."""
    f = np.asarray(triangles)
    return f[:, ::-1].copy() if signed_volume_mm3(vertices, f) < 0.0 else f


def scalp_from_volume(
    data: np.ndarray,
    affine: np.ndarray,
    threshold: float | None = None,
    step_size: int = 1,
    source: str = "volume",
) -> ScalpSurface:
    """Scalp surface of a T1-weighted volume: threshold, largest component, holes filled,
    marching cubes, mapped to world coordinates by the affine.

    Parameters
    ----------
    data : (I, J, K) array
        Intensities (any dtype); the head is brighter than the air around it.
    affine : (4, 4) array
        Voxel (i, j, k) to world (RAS, mm), as nibabel's ``img.affine``; any orientation,
        voxel size or obliquity, a reflection included (winding is fixed afterwards).
    threshold : float, optional
        Head/air threshold; default Otsu's on the whole volume (skimage), which separates the
        air's noise from tissue.
    step_size : int
        Marching-cubes step in voxels (2 quarters the triangles of a 1 mm T1).
    source : str
        Label for the surface.

    Returns
    -------
    ScalpSurface
        Outward-wound surface in world mm.

    Raises
    ------
    ValueError
        A volume that is not 3-D, a singular or non-finite affine, nothing above the threshold.
    """
    from scipy import ndimage
    from skimage.filters import threshold_otsu
    from skimage.measure import marching_cubes

    vol = np.asarray(data, dtype=np.float32)
    if vol.ndim == 4 and vol.shape[3] == 1:
        vol = vol[..., 0]
    if vol.ndim != 3 or min(vol.shape) < 3:
        raise ValueError(f"the T1 must be a 3-D volume (I, J, K >= 3), got shape {vol.shape}")
    A = np.asarray(affine, dtype=np.float64)
    if A.shape != (4, 4) or not np.all(np.isfinite(A)) or abs(np.linalg.det(A[:3, :3])) < 1e-9:
        raise ValueError("the affine must be a finite, invertible (4, 4) voxel-to-world matrix")
    finite = np.isfinite(vol)
    vol = np.where(finite, vol, 0.0)
    thr = float(threshold_otsu(vol)) if threshold is None else float(threshold)
    # The head is what the air around it cannot reach: dark tissue inside (skull, CSF,
    # sinuses) separates the bright scalp from the brain, so the largest bright component
    # would be the brain; the air, connected to the volume's border, is one thing for sure.
    air, _ = ndimage.label(vol <= thr)
    border = np.unique(
        np.concatenate([air[[0, -1]].ravel(), air[:, [0, -1]].ravel(), air[:, :, [0, -1]].ravel()])
    )
    border = border[border > 0]
    head = ~np.isin(air, border)
    labels, n = ndimage.label(head)
    if n == 0:
        raise ValueError(f"no voxel of the T1 is above the threshold {thr:g}: no head in it")
    # Bright noise specks in the air are their own small components: keep the largest.
    sizes = np.bincount(labels.ravel())[1:]
    head = labels == (1 + int(np.argmax(sizes)))
    # The skin is where the intensity is halfway between air and scalp (partial volume), not
    # where the mask's edge is: Otsu's threshold sits low (the air's share is large), which put
    # the surface half a voxel outside. Inside, dark tissue is lifted to the scalp's level so
    # it makes no inner surface; specks outside are dropped to the air's level.
    air_level = float(np.median(vol[~head]))
    shell = head & ~ndimage.binary_erosion(head, iterations=3)
    scalp_level = float(np.percentile(vol[shell], 90))
    level = 0.5 * (air_level + scalp_level)
    field = np.where(head, vol, np.minimum(vol, level))
    inner = ndimage.binary_erosion(head, iterations=2)
    field = np.where(inner, np.maximum(field, scalp_level), field)
    # Pad so a head cut by the field of view (the neck) still gives a closed surface.
    padded = np.pad(field, 1, constant_values=air_level)
    padded = ndimage.gaussian_filter(padded, 0.5)
    verts, faces, _, _ = marching_cubes(padded, level=level, step_size=int(step_size))
    ijk = verts - 1.0
    world = ijk @ A[:3, :3].T + A[:3, 3]
    faces = outward(world, faces.astype(np.int64))
    return ScalpSurface(world, faces, source=f"{source} (threshold {thr:.4g}, skin at {level:.4g})")


@dataclass(frozen=True)
class FaceCheck:
    """What of the face a surface keeps, and so what a markerless registration may use.

    Attributes
    ----------
    has_nose : bool
        A nose stands at least ``NOSE_MIN_PROTRUSION_MM`` proud of the face beside it.
    nose_protrusion_mm : float
        The largest midline protrusion over the band 15-20 mm beside it (mm); nan if the
        surface has too few points in front to tell.
    nose_tip_mm : (3,) array
        The most protruding midline point (RAS mm), nan when none.
    has_forehead : bool
        Anterior-facing surface above the eyes (the part defacing tools keep).
    defaced : bool
        No nose on a surface fine enough to show one: the face was removed (defacing) or is
        outside the field of view.
    usable : str
        What registration can still use, in words.
    """

    has_nose: bool
    nose_protrusion_mm: float
    nose_tip_mm: np.ndarray
    has_forehead: bool
    defaced: bool
    usable: str


def face_check(surface: ScalpSurface) -> FaceCheck:
    """Find the nose and forehead of a scalp surface in RAS; a surface without a nose is defaced.

    The nose tip is the most anterior point within 15 mm of the midline (a head turned in the
    scanner has its nose a few mm off it); it must stand ``NOSE_MIN_PROTRUSION_MM`` ahead of
    the face 15-20 mm beside it at the same height. The library's heads stand 9-19 mm ahead,
    a human nose more; a face cut flat or removed leaves the most anterior point on the
    forehead or the cut, 1-3 mm ahead of its sides (sim.mri_phantom's defaced T1s, at 2 and
    3 mm voxels). The midline is the
    bounding box's centre in x, so the head must be roughly upright in RAS (as a T1 is).
    """
    v, n = surface.vertices_mm, surface.vertex_normals
    c = surface.centre_mm
    f = surface.triangles
    edge_mm = float(np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)))
    if edge_mm > MAX_EDGE_MM:
        return FaceCheck(
            False,
            np.nan,
            np.full(3, np.nan),
            False,
            False,
            f"the surface is too coarse to find a face (median edge {edge_mm:.1f} mm > "
            f"{MAX_EDGE_MM:g}): give a finer head model for a markerless registration",
        )
    mid = np.flatnonzero((v[:, 1] > c[1]) & (np.abs(v[:, 0] - c[0]) < _MIDLINE_MM))
    best, tip = np.nan, np.full(3, np.nan)
    if len(mid):
        tip = v[mid[np.argmax(v[mid, 1])]].copy()
        dx = np.abs(v[:, 0] - tip[0])
        beside = (
            (v[:, 1] > c[1])
            & (dx > _BESIDE_NOSE_MM[0])
            & (dx < _BESIDE_NOSE_MM[1])
            & (np.abs(v[:, 2] - tip[2]) < _BAND_MM)
        )
        if beside.any():
            best = float(tip[1] - v[beside, 1].max())
    has_nose = bool(np.isfinite(best) and best >= NOSE_MIN_PROTRUSION_MM)
    # Forehead: anterior-facing surface in the upper front of the head.
    front = v[:, 1] > c[1]
    upper = v[:, 2] > (c[2] if not has_nose else tip[2] + 25.0)
    forehead = front & upper & (n[:, 1] > 0.6) & (np.abs(v[:, 0] - c[0]) < 40.0)
    has_forehead = bool(forehead.sum() >= 20)
    if has_nose:
        usable = "the face: forehead, brows, nose and cheeks (markerless registration)"
    elif has_forehead:
        usable = (
            "defaced (no nose): only the forehead and the scalp are left; a markerless fit on "
            "them is weak about the head's long axis, so register from fiducials (nasion, LPA, "
            "RPA) and refine on the forehead"
        )
    else:
        usable = (
            "no face and no forehead: markerless registration is impossible; register from "
            "fiducials (nasion, LPA, RPA)"
        )
    return FaceCheck(has_nose, best, tip, has_forehead, not has_nose, usable)


def face_region_mask(surface: ScalpSurface, check: FaceCheck | None = None) -> np.ndarray:
    """(n,) bool: the hair-free face of the surface (forehead, brows, nose, cheeks) that a
    camera sees as the MRI does: anterior-facing, in front of the head's middle, from 70 mm
    below the nose tip to 45 mm above it (the hairline of an adult forehead is 50-70 mm above
    the tip). Without a nose (defaced), the anterior-facing surface of the forehead only."""
    check = face_check(surface) if check is None else check
    v, n = surface.vertices_mm, surface.vertex_normals
    c = surface.centre_mm
    front = (v[:, 1] > c[1] + 0.1 * surface.extent_mm[1]) & (n[:, 1] > 0.2)
    if check.has_nose:
        z0 = check.nose_tip_mm[2]
        band = (v[:, 2] > z0 - 70.0) & (v[:, 2] < z0 + 45.0)
    else:
        band = v[:, 2] > c[2]
    return front & band
