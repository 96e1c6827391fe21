"""Check a head hypothesis against a head template: a sphere of head size fitted to its points.

A head seen from any side is a cap of a roughly spherical surface 7-11 cm in radius; a wall,
a door or a cabinet front is flat (a sphere fit gives a radius of metres) and a chest is
curved far more gently. The check fits a sphere to the hypothesis's points by linear least
squares, trims the outliers and refits twice (hair fringe, an ear, a shoulder corner), and
scores the fit like a registration: the fraction of points within a tolerance of the sphere,
times how plausible the radius is for a head.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TemplateSettings:
    """Head template parameters; lengths in metres.

    Attributes
    ----------
    radius_m : float
        Radius of the template sphere (a head's mean radius of curvature seen from the front
        or side).
    min_radius_m, max_radius_m : float
        A fitted radius outside this range is not a head.
    inlier_m : float
        A point within this distance of the fitted sphere is an inlier (registration fitness).
    min_fitness : float
        Fewer inliers than this fraction of the points is not a head.
    flat_rms_m : float
        Points within this RMS distance of their best plane are flat (not a head): a head's
        cap strays 2-4 cm from its plane, a wall or board only by the sensor's noise (1-4 mm).
    min_points : int
        Fewer points than this cannot be checked (not a head).
    max_points : int
        The fit uses at most this many points (an even subsample).
    """

    radius_m: float = 0.125
    min_radius_m: float = 0.07
    max_radius_m: float = 0.2
    inlier_m: float = 0.008
    min_fitness: float = 0.3
    flat_rms_m: float = 0.006
    min_points: int = 60
    max_points: int = 1500

    def __post_init__(self) -> None:
        if not 0.0 < self.min_radius_m <= self.radius_m <= self.max_radius_m:
            raise ValueError(
                "need 0 < min_radius_m <= radius_m <= max_radius_m, got "
                f"{self.min_radius_m}, {self.radius_m}, {self.max_radius_m}"
            )
        if self.inlier_m <= 0 or not 0.0 <= self.min_fitness <= 1.0 or self.min_points < 4:
            raise ValueError("need inlier_m > 0, min_fitness in [0, 1], min_points >= 4")


@dataclass(frozen=True)
class TemplateFit:
    """A sphere fitted to a hypothesis's points.

    Attributes
    ----------
    centre_cam : (3,) float64
        Sphere centre in the camera frame, metres (nan when the fit failed).
    radius_m : float
        Fitted radius, metres (inf for a flat or failed fit).
    rmse_m : float
        RMS distance of the inliers to the sphere, metres.
    fitness : float
        Fraction of the points within ``inlier_m`` of the sphere.
    n_points : int
        Points the fit saw.
    score : float
        ``fitness`` times the radius's plausibility (1 at ``radius_m``, falling to 0.5 at the
        range's ends), 0 when the fit is rejected.
    reason : str
        Why it was rejected ("" when accepted).
    """

    centre_cam: np.ndarray
    radius_m: float
    rmse_m: float
    fitness: float
    n_points: int
    score: float
    reason: str

    @property
    def ok(self) -> bool:
        """True when the points fit a head-sized sphere."""
        return self.reason == ""


def fit_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic least-squares sphere through points.

    Parameters
    ----------
    points : (n, 3) float
        Points, metres; n >= 4.

    Returns
    -------
    centre : (3,) float64
        Centre, metres (nan for a degenerate set).
    radius_m : float
        Radius, metres (inf for a degenerate or flat set).
    """
    p = np.asarray(points, dtype=np.float64)
    mean = p.mean(axis=0)
    q = p - mean  # centred: the normal equations stay well conditioned at 1-2 m
    a = np.hstack([2.0 * q, np.ones((q.shape[0], 1))])
    b = np.einsum("ij,ij->i", q, q)
    sol, _, rank, _ = np.linalg.lstsq(a, b, rcond=None)
    if rank < 4:
        return np.full(3, np.nan), float("inf")
    c = sol[:3]
    r2 = sol[3] + c @ c
    if not np.isfinite(r2) or r2 <= 0:
        return np.full(3, np.nan), float("inf")
    return c + mean, float(np.sqrt(r2))


def check_head_template(
    points: np.ndarray, settings: TemplateSettings | None = None
) -> TemplateFit:
    """Fit the head template (a sphere of head size) to a hypothesis's points and score it.

    Parameters
    ----------
    points : (n, 3) float
        The hypothesis's surface points in the camera frame, metres.
    settings : TemplateSettings, optional
        Defaults when None.

    Returns
    -------
    TemplateFit
        ``score`` 0 and a ``reason`` when the points are too few, flat (a plane fits them
        within ``flat_rms_m``, or the sphere's radius is metres), not head-sized, do not bulge
        towards the camera, or fit poorly.
    """
    s = settings or TemplateSettings()
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]

    def rejected(reason, c=None, r=float("inf"), rmse=float("nan"), fit=0.0):
        c = np.full(3, np.nan) if c is None else c
        return TemplateFit(c, r, rmse, fit, n, 0.0, reason)

    if n < s.min_points:
        return rejected("few points")
    if n > s.max_points:
        p = p[:: -(-n // s.max_points)]
    # A plane that explains the points to within sensor noise: a wall, a door, a board.
    q = p - p.mean(axis=0)
    plane_rms_m = float(np.linalg.svd(q, compute_uv=False)[-1] / np.sqrt(q.shape[0]))
    if plane_rms_m < s.flat_rms_m:
        return rejected("flat")
    keep = np.ones(p.shape[0], dtype=bool)
    c, r = fit_sphere(p)
    for _ in range(2):
        if not np.isfinite(r):
            break
        dist = np.abs(np.linalg.norm(p - c, axis=1) - r)
        # Trim at 2.5 tolerances: the nose, an ear or a shoulder corner do not bend the cap.
        keep = dist < max(2.5 * s.inlier_m, 2.5 * float(np.sqrt(np.mean(dist[keep] ** 2))))
        if keep.sum() < s.min_points:
            break
        c, r = fit_sphere(p[keep])
    if not np.isfinite(r) or r > 10.0 * s.max_radius_m:
        return rejected("flat")
    dist = np.abs(np.linalg.norm(p - c, axis=1) - r)
    inl = dist < s.inlier_m
    fitness = float(inl.mean())
    rmse = float(np.sqrt(np.mean(dist[inl] ** 2))) if inl.any() else float("nan")
    if c[2] <= float(np.percentile(p[:, 2], 10)):
        # The centre must lie behind the surface's near end: a head bulges towards the camera
        # (a concave corner of a room, or the inside of a headrest's wings, does not). Not
        # behind the median: a turned head shows so much of its side that the median point
        # lies about as deep as its centre.
        return rejected("concave", c, r, rmse, fitness)
    if not s.min_radius_m <= r <= s.max_radius_m:
        return rejected("not head-sized", c, r, rmse, fitness)
    if fitness < s.min_fitness:
        return rejected("poor fit", c, r, rmse, fitness)
    # Radius plausibility: a Gaussian in log radius, 0.5 at the nearer end of the range.
    end = s.min_radius_m if r < s.radius_m else s.max_radius_m
    x = np.log(r / s.radius_m) / np.log(end / s.radius_m)
    plaus = float(np.exp(-np.log(2.0) * x * x))
    return TemplateFit(c, r, rmse, fitness, n, fitness * plaus, "")
