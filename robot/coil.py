"""The TMS coil the arm carries: a procedural figure-of-eight mesh in the coil frame C.

The tool of the robot model (hung off the flange by ``T_flange_coil``): the simulator renders
and collides it, the recorder draws it in Foxglove.

Coil frame C: origin at the centre of the coil's bottom face (the face that touches the
scalp), +z out of that face toward the head, +y along the line through the two wing centres,
+x along the handle's opposite direction (the handle leaves the body toward -x). The body lies
in ``-thickness <= z <= 0``. Units are metres.
"""

from __future__ import annotations

import numpy as np

WING_DIAMETER_M = 0.070
WING_SPACING_M = 0.074  # centre-to-centre
THICKNESS_M = 0.015


def _cylinder(radius, z0, z1, n, centre=(0.0, 0.0)):
    """Closed cylinder along z: vertices (2n + 2, 3), outward triangles (4n, 3)."""
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ring = np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], 1)
    bottom = np.column_stack([ring, np.full(n, z0)])
    top = np.column_stack([ring, np.full(n, z1)])
    v = np.vstack([bottom, top, [[centre[0], centre[1], z0], [centre[0], centre[1], z1]]])
    i = np.arange(n)
    j = (i + 1) % n
    cb, ct = 2 * n, 2 * n + 1
    sides = np.vstack([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)])
    caps = np.vstack(
        [np.stack([np.full(n, cb), j, i], 1), np.stack([np.full(n, ct), n + i, n + j], 1)]
    )
    return v, np.vstack([sides, caps])


def _box(lo, hi):
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array(
        [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
         [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]]
    )  # fmt: skip
    f = np.array(
        [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
         [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]]
    )  # fmt: skip
    return v, f


def _rotate_y(v, angle):
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return v @ R.T


def coil_mesh(segments: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Figure-of-eight coil: two flat wings, a bridge between them and a handle.

    The parts are separate closed shells that overlap (fine for ray casting and point
    sampling; not a single watertight solid).

    Parameters
    ----------
    segments : int
        Facets around each wing.

    Returns
    -------
    vertices : np.ndarray
        (V, 3) float64, metres, coil frame C.
    triangles : np.ndarray
        (F, 3) int32.
    """
    if segments < 8:
        raise ValueError(f"segments must be >= 8, got {segments}")
    r = 0.5 * WING_DIAMETER_M
    parts = [
        _cylinder(r, -THICKNESS_M, 0.0, segments, (0.0, 0.5 * WING_SPACING_M)),
        _cylinder(r, -THICKNESS_M, 0.0, segments, (0.0, -0.5 * WING_SPACING_M)),
        _box((-0.02, -0.02, -THICKNESS_M), (0.02, 0.02, 0.0)),
    ]
    # Handle: 150 mm long, 30 mm wide, leaving the body at -x and tilted 20 deg away from the
    # head (toward -z).
    hv, hf = _box((-0.15, -0.015, -0.012), (0.0, 0.015, 0.0))
    hv = _rotate_y(hv, np.radians(20.0)) + [-0.03, 0.0, -0.003]
    parts.append((hv, hf))
    vertices, triangles, offset = [], [], 0
    for v, f in parts:
        vertices.append(v)
        triangles.append(f + offset)
        offset += len(v)
    return np.vstack(vertices).astype(np.float64), np.vstack(triangles).astype(np.int32)


def coil_face_points(spacing_m: float = 0.004) -> np.ndarray:
    """Points (N, 3) on the coil's contact face (z = 0) and wing rims, for clearance checks."""
    r = 0.5 * WING_DIAMETER_M
    g = np.arange(-r, r + 1e-12, spacing_m)
    gx, gy = np.meshgrid(g, g)
    disc = np.stack([gx.ravel(), gy.ravel()], 1)
    disc = disc[np.linalg.norm(disc, axis=1) <= r]
    pts = []
    for cy in (0.5 * WING_SPACING_M, -0.5 * WING_SPACING_M):
        pts.append(np.column_stack([disc + [0.0, cy], np.zeros(len(disc))]))
        a = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
        for z in (0.0, -0.5 * THICKNESS_M, -THICKNESS_M):
            pts.append(np.column_stack([r * np.cos(a), cy + r * np.sin(a), np.full(64, z)]))
    return np.vstack(pts)
