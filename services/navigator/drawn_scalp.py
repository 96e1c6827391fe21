"""The plan's scalp as a viewer draws it: decimated, in metres, as a ``ScalpMesh`` message.

The surface registration used (``ScalpSurface``, RAS mm) is reduced to at most
``max_triangles`` by quadric edge collapse (open3d's ``simplify_quadric_decimation``, which
keeps the shape where it curves) and put on ``navigator/scalp``, so ``tmsbot view`` and a
recording's Foxglove export show the MRI scalp where the registration puts it, on any host,
without the head-model file.
"""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.navigation import MAX_DRAWN_TRIANGLES, ScalpMesh
from tmsbot.services.navigator.head_model import ScalpSurface

#: Triangles drawn by default: ~240 kB on the bus, finer than a viewer shows a head.
DRAWN_TRIANGLES = 10_000


def decimated(scalp: ScalpSurface, max_triangles: int = DRAWN_TRIANGLES):
    """(V, 3) float64 vertices (mm) and (F, 3) int64 triangles of ``scalp`` with at most
    ``max_triangles`` triangles (unchanged when it has no more)."""
    if not 1 <= max_triangles <= MAX_DRAWN_TRIANGLES:
        raise ValueError(f"max_triangles must be 1..{MAX_DRAWN_TRIANGLES}, got {max_triangles}")
    v, f = scalp.vertices_mm, scalp.triangles
    if len(f) <= max_triangles:
        return v, f
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32))
    )
    mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=int(max_triangles))
    mesh.remove_unreferenced_vertices()
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles, dtype=np.int64)


def scalp_message(header, scalp: ScalpSurface, max_triangles: int = DRAWN_TRIANGLES) -> ScalpMesh:
    """The ``navigator/scalp`` message of ``scalp`` (``header.frame_id`` should be "mri")."""
    v_mm, f = decimated(scalp, max_triangles)
    return ScalpMesh.from_arrays(header, v_mm * 1e-3, f, head_model=str(scalp.source))
