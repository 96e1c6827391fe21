"""How far a planned coil stays off the scalp: its contact face and wing rims, not its centre.

A target file gives the coil centre's distance from the scalp (SimNIBS's ``distance``, 4 mm by
default), but a coil ~14 cm across, set along a normal averaged over its footprint, can reach
the scalp nearer at a rim: the ``long_narrow`` head's C3 plan put the rim 1.6 mm off with the
centre 5 mm out, and ~1 mm of tracking error then touched. :func:`coil_clearance_mm` measures
the smallest signed distance of the coil's face and rim points (``tmsbot.robot.coil``) to the
scalp; :func:`offset_for_clearance` is the coil centre's distance that gives a wanted one.
"""

from __future__ import annotations

import numpy as np

from tmsbot.robot.coil import coil_face_points
from tmsbot.services.navigator.head_model import ScalpSurface

#: Points on the coil's face and rims in its frame C (mm), once.
_FACE_MM = coil_face_points() * 1e3


def coil_points_mm(matsimnibs: np.ndarray) -> np.ndarray:
    """(n, 3) the coil's contact face and wing rims (RAS, mm) at a ``matsimnibs`` pose."""
    from tmsbot.services.navigator.targets import R_SIMNIBS_C

    M = np.asarray(matsimnibs, dtype=np.float64)
    R_mri_c = M[:3, :3] @ R_SIMNIBS_C
    return _FACE_MM @ R_mri_c.T + M[:3, 3]


def coil_clearance_mm(matsimnibs: np.ndarray, scalp: ScalpSurface) -> tuple[float, np.ndarray]:
    """The coil's smallest distance to the scalp (mm; negative: inside it) and where (3,).

    Each face or rim point's distance to the nearest point of the scalp's triangles (open3d's
    ray-casting scene: exact on a coarse mesh too, where a nearest vertex was 2.6 mm off on a
    320-triangle scalp), signed by that triangle's outward normal.
    """
    import open3d as o3d

    p = coil_points_mm(matsimnibs)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(scalp.vertices_mm.astype(np.float32)),
        o3d.core.Tensor(scalp.triangles.astype(np.uint32)),
    )
    found = scene.compute_closest_points(o3d.core.Tensor(p.astype(np.float32)))
    offset = p - found["points"].numpy().astype(np.float64)
    sign = np.where(np.einsum("ij,ij->i", offset, found["primitive_normals"].numpy()) < 0, -1, 1)
    height = sign * np.linalg.norm(offset, axis=1)
    k = int(np.argmin(height))
    return float(height[k]), p[k]


def offset_for_clearance(
    matsimnibs: np.ndarray, scalp: ScalpSurface, clearance_mm: float, iterations: int = 3
) -> tuple[np.ndarray, float]:
    """The pose moved out along its own z (away from the head) until the coil's clearance is
    at least ``clearance_mm``, and the clearance reached; the pose unchanged if it already is.

    Moving out by the shortfall raises a point's height by the shortfall times the cosine
    between the coil's z and the scalp's normal there: a few steps settle it.
    """
    M = np.array(matsimnibs, dtype=np.float64)
    clearance, _ = coil_clearance_mm(M, scalp)
    for _ in range(iterations):
        short = clearance_mm - clearance
        if short <= 1e-3:
            break
        M[:3, 3] -= (short + 1e-3) * M[:3, 2]  # z points into the head: out is -z
        clearance, _ = coil_clearance_mm(M, scalp)
    return M, clearance
