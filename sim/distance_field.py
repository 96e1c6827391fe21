"""Signed distance to a closed surface (the head), for the simulator's coil contact check.

Exact-enough distances come from dense area-uniform surface samples: the distance of a point
along the normal of its nearest sample (point-to-plane), which near a smooth surface is the
signed distance to well under 0.1 mm. A k-d tree query of that kind is slow for the coil's
points, which all sit at about the same distance from a sphere-like cloud (~4 ms for 860 points,
at 30 Hz, on the simulator's critical core). So the distance is sampled once on a regular grid
around the surface and read by trilinear interpolation (~0.1 ms); points outside the grid fall
back to the samples. All lengths in metres, points in the surface's own frame.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.ndimage import map_coordinates
from scipy.spatial import cKDTree


def surface_samples(vertices: np.ndarray, triangles: np.ndarray, n: int = 200_000, seed: int = 0):
    """Area-uniform surface samples (n, 3) m, their outward normals (n, 3), and a k-d tree."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    rng = np.random.default_rng(seed)
    face = rng.choice(len(triangles), size=n, p=area / area.sum())
    r1, r2 = rng.random((2, n))
    s1 = np.sqrt(r1)
    points = (
        (1 - s1)[:, None] * a[face]
        + (s1 * (1 - r2))[:, None] * b[face]
        + (s1 * r2)[:, None] * c[face]
    )
    normals = cross[face] / (2.0 * area[face])[:, None]
    return points, normals, cKDTree(points)


def _along_normal(p: np.ndarray, samples, k: np.ndarray) -> np.ndarray:
    """Distances (n,) of points ``p`` (n, 3) along the normals of samples ``k`` (n,)."""
    points, normals, _ = samples
    return np.einsum("ij,ij->i", p - points[k], normals[k])


class SurfaceDistance:
    """Signed distance (m, negative inside) to the surface of a closed, outward-wound mesh.

    Parameters
    ----------
    vertices : (V, 3) float
        Mesh vertices (m).
    triangles : (F, 3) int
        Triangles, counter-clockwise seen from outside.
    spacing_m : float
        Grid spacing; the interpolation error near a surface of curvature k is about
        ``spacing^2 k / 8`` (0.01 mm at 3 mm on a 90 mm scalp).
    margin_m : float
        How far beyond the surface's bounding box the grid reaches.
    band_m : float
        Grid nodes nearer the surface than this get the dense samples' distance; the others
        the coarse samples' (their sign is right, their size approximate).
    """

    def __init__(
        self,
        vertices: np.ndarray,
        triangles: np.ndarray,
        spacing_m: float = 0.003,
        margin_m: float = 0.03,
        band_m: float = 0.012,
    ) -> None:
        self._dense = surface_samples(vertices, triangles)
        self._coarse = surface_samples(vertices, triangles, n=2000, seed=1)
        self.spacing_m = float(spacing_m)
        self.lower_m = vertices.min(axis=0) - margin_m
        upper = vertices.max(axis=0) + margin_m
        shape = np.ceil((upper - self.lower_m) / self.spacing_m).astype(int) + 1
        axes = [self.lower_m[i] + self.spacing_m * np.arange(shape[i]) for i in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        sd = self._from_samples(nodes, self._coarse)
        near = np.abs(sd) < band_m
        sd[near] = self._from_samples(nodes[near], self._dense)
        self.grid = sd.reshape(tuple(shape)).astype(np.float32)
        self._upper_index = shape - 1

    @staticmethod
    def _from_samples(p: np.ndarray, samples) -> np.ndarray:
        _, k = samples[2].query(p)
        return _along_normal(p, samples, k)

    def exact(self, p: np.ndarray) -> np.ndarray:
        """Signed distances (n,) of points ``p`` (n, 3) from the dense samples (slow, exact)."""
        p = np.asarray(p, dtype=np.float64)
        dist, k = self._dense[2].query(p, distance_upper_bound=0.010)
        sd = self._from_samples(p, self._coarse)
        near = np.isfinite(dist)
        if near.any():
            sd[near] = _along_normal(p[near], self._dense, k[near])
        return sd

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """Signed distances (n,) of points ``p`` (n, 3): the grid, interpolated; points
        outside it from the samples."""
        p = np.asarray(p, dtype=np.float64)
        index = (p - self.lower_m) / self.spacing_m
        inside = np.all((index >= 0.0) & (index <= self._upper_index), axis=1)
        sd = np.empty(len(p))
        if inside.any():
            sd[inside] = map_coordinates(self.grid, index[inside].T, order=1, mode="nearest")
        if not inside.all():
            sd[~inside] = self.exact(p[~inside])
        return sd


@functools.lru_cache(maxsize=1)
def head_distance() -> SurfaceDistance:
    """The simulator's head (``head_model.head_mesh()``), built once per process (~1 s)."""
    from tmsbot.sim.head_model import head_mesh

    return SurfaceDistance(*head_mesh())
