"""Triangle meshes of the clinic's furniture and body: boxes, a boxy superellipsoid torso, the
rest rings of an elliptic tube (the neck), and the grid triangulation and smoothstep they share."""

from __future__ import annotations

import numpy as np


def box_mesh(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box from corner ``lo`` to ``hi`` (3,) m: (8, 3) vertices, (12, 3)
    triangles, counter-clockwise seen from outside."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if np.any(hi <= lo):
        raise ValueError(f"box needs hi > lo on every axis, got {lo} and {hi}")
    v = np.array([[(hi if i >> k & 1 else lo)[k] for k in range(3)] for i in range(8)])
    f = np.array(
        [
            [0, 2, 1], [1, 2, 3],  # -z
            [4, 5, 6], [5, 7, 6],  # +z
            [0, 1, 4], [1, 5, 4],  # -y
            [2, 6, 3], [3, 6, 7],  # +y
            [0, 4, 2], [2, 4, 6],  # -x
            [1, 3, 5], [3, 7, 5],  # +x
        ]
    )  # fmt: skip
    return v, f


def grid_triangles(rows: int, cols: int, wrap: bool) -> np.ndarray:
    """Triangles of a (rows, cols) vertex grid, rows along a tube, columns around it."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    a = r * cols + c
    b = r * cols + (c + 1) % cols
    return np.concatenate(
        [np.stack([a, b, a + cols], -1), np.stack([b, b + cols, a + cols], -1)]
    ).reshape(-1, 3)


def _spow(x: np.ndarray, e: float) -> np.ndarray:
    return np.sign(x) * np.abs(x) ** e


def torso_mesh(
    half_m: tuple[float, float, float],
    shoulder_drop_m: float = 0.05,
    n_lat: int = 28,
    n_lon: int = 48,
) -> tuple[np.ndarray, np.ndarray]:
    """A boxy superellipsoid torso centred at the origin (semi-axes ``half_m`` (x, y, z) m),
    its top sloping down by ``shoulder_drop_m`` from the neck to the shoulders' ends. Returns
    (V, 3) vertices and (F, 3) triangles."""
    lat = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_lat)
    lon = np.linspace(-np.pi, np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    e_v, e_h = 0.35, 0.6  # < 1: boxy; the vertical exponent makes the shoulders square-ish
    cl = _spow(np.cos(la), e_v)
    x = half_m[0] * cl * _spow(np.cos(lo), e_h)
    y = half_m[1] * cl * _spow(np.sin(lo), e_h)
    z = half_m[2] * _spow(np.sin(la), e_v)
    # Sloping shoulders: the upper part drops toward the sides, most at the top.
    z = z - shoulder_drop_m * (y / half_m[1]) ** 2 * smoothstep(z / half_m[2], 0.0, 1.0)
    v = np.stack([x, y, z], -1).reshape(-1, 3)
    f = grid_triangles(n_lat, n_lon, wrap=True)
    # The poles' rows collapse to points: degenerate triangles are harmless to ray casting.
    return v, f


def tube_rest(
    centre_xy: np.ndarray, radii: tuple[float, float], z_m: np.ndarray, n_around: int = 20
) -> np.ndarray:
    """(len(z_m) * n_around, 3) rest vertices of an elliptic tube, rings along z."""
    a = np.linspace(0.0, 2.0 * np.pi, n_around, endpoint=False)
    ring = np.stack([radii[0] * np.cos(a), radii[1] * np.sin(a)], -1) + centre_xy
    v = np.empty((len(z_m), n_around, 3))
    v[..., :2] = ring
    v[..., 2] = np.asarray(z_m)[:, None]
    return v.reshape(-1, 3)


def smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Hermite step of ``x`` from 0 at ``lo`` to 1 at ``hi`` (clipped outside), same shape."""
    s = np.clip((np.asarray(x) - lo) / (hi - lo), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)
