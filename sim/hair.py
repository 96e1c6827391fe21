"""Hair the depth camera sees and an MRI does not: a layer 3-10 mm over the scalp where the
head has hair, varying smoothly, with holes (IR-absorbing strands the Kinect measures nothing
on).

The MRI's scalp is the skin (hair gives no T1 signal), so a registration of the MRI to the
camera must discount what lies over the hairline; the simulator's head carries this layer when
``SimSettings.hair`` is on, and the navigator's registration tests and benches use the same.
"""

from __future__ import annotations

import numpy as np

from tmsbot.sim.head_library import HeadShape

#: Thickness range of the hair layer (mm).
HAIR_MM = (3.0, 10.0)
#: Share of the hair's triangles that absorb the camera's IR (holes in the depth image).
HOLE_SHARE = 0.3


def hair_mesh(
    head: HeadShape,
    rng: np.random.Generator,
    hair_mm: tuple[float, float] = HAIR_MM,
    forehead: bool = False,
    hole_share: float = HOLE_SHARE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The head as the camera sees it: (vertices (n, 3) m, triangles (m, 3), IR-absorbing (m,)).

    Vertices of the head's hair triangles (``head.ir_absorbing``) move out along their normal
    by ``hair_mm[0]`` .. ``hair_mm[1]`` (a smooth wave over the head, so neighbouring strands
    agree); ``hole_share`` of the hair triangles absorb the IR. ``forehead`` covers the
    forehead too (a fringe), which the MRI's face region expects bare.

    Raises
    ------
    ValueError
        A thickness range that is negative or reversed, a share outside [0, 1].
    """
    lo_mm, hi_mm = (float(x) for x in hair_mm)
    if not 0.0 <= lo_mm <= hi_mm:
        raise ValueError(f"hair_mm must be 0 <= low <= high, got {hair_mm}")
    if not 0.0 <= hole_share <= 1.0:
        raise ValueError(f"hole_share must be in [0, 1], got {hole_share}")
    v = head.vertices.copy()
    tri = head.triangles
    hair = head.ir_absorbing.copy()
    if forehead:
        d = head.vertices / np.linalg.norm(head.vertices, axis=1, keepdims=True)
        fringe = (d[:, 0] > 0.5) & (d[:, 2] > 0.1)
        hair |= fringe[tri].all(axis=1)
    hv = np.unique(tri[hair])
    n = head._vertex_normals()
    lo, hi = lo_mm * 1e-3, hi_mm * 1e-3
    wave = 0.5 + 0.5 * np.sin(40.0 * v[hv, 0] + 3.0) * np.cos(30.0 * v[hv, 1])
    v[hv] += (lo + (hi - lo) * wave)[:, None] * n[hv]
    absorbing = hair & (rng.random(len(tri)) < hole_share)
    return v, tri, absorbing
