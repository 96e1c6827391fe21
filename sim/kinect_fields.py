"""Smooth random fields on the pixel grid, correlated in space and time, for the Kinect v2
model's correlated depth noise and hair holes, and the depth floor such a field sets for a
tracker (``field_common_mode_rms_m``)."""

from __future__ import annotations

import numpy as np

from tmsbot.sim.kinect_noise import SensorProfile


class SmoothField:
    """Unit-variance random field on the pixel grid with Gaussian spatial correlation of length
    ``length_px`` and exponential temporal correlation (time constant ``tau_s``), by random
    Fourier features: ``F = sqrt(2/K) sum_i cos(kx_i u + ky_i v + phi_i)``, the phases taking
    a random walk of variance ``2 dt / tau`` per step (so ``E[F_t F_t+dt] = exp(-dt / tau)``).
    Evaluated separably, ``cos(a + b) = cos a cos b - sin a sin b``, as two small matrix
    products over the requested rectangle."""

    def __init__(self, rng: np.random.Generator, length_px: float, tau_s: float, k: int = 32):
        self.k = k
        self.kx = rng.standard_normal(k) / length_px
        self.ky = rng.standard_normal(k) / length_px
        self.phase = rng.uniform(0.0, 2.0 * np.pi, k)
        self.tau_s = tau_s

    def step(self, rng: np.random.Generator, dt_s: float) -> None:
        self.phase = self.phase + np.sqrt(2.0 * dt_s / self.tau_s) * rng.standard_normal(self.k)

    def window(self, u0: int, u1: int, v0: int, v1: int) -> np.ndarray:
        """(v1 - v0, u1 - u0) field values."""
        au = np.outer(np.arange(u0, u1), self.kx) + self.phase  # (w, K)
        bv = np.outer(np.arange(v0, v1), self.ky)  # (h, K)
        # cos b cos a - sin b sin a as one product of stacked (h, 2K) and (2K, w) factors.
        left = np.concatenate([np.cos(bv), -np.sin(bv)], axis=1)
        right = np.concatenate([np.cos(au), np.sin(au)], axis=1).T
        return np.sqrt(2.0 / self.k) * (left @ right)

    def at(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Field values (n,) at integer pixels ``u``, ``v`` (n,): the window over their
        bounding box (two small BLAS products), indexed; evaluating n K cosines directly
        cost seven times more."""
        u0, v0 = int(u.min()), int(v.min())
        return self.window(u0, int(u.max()) + 1, v0, int(v.max()) + 1)[v - v0, u - u0]


def field_common_mode_rms_m(
    profile: SensorProfile,
    u_px: np.ndarray,
    v_px: np.ndarray,
    z_m: np.ndarray,
    r_rel: np.ndarray | float = 0.0,
    n_frames: int = 120,
    reference_frames: int = 8,
    trials: int = 200,
    seed: int = 0,
) -> float:
    """RMS (m) of the correlated depth field's mean over a set of pixels, relative to that
    mean over the first ``reference_frames`` frames, over the frames after them and over
    ``trials`` independent fields (Monte Carlo of this model's own field).

    Why it matters: a depth offset common to every pixel of a head moves each of its points
    along its own viewing ray by the same amount; for a head ~1 m away that is a translation
    along the line of sight (plus a scale change of offset / depth, 3e-4 for 0.3 mm: far below
    the noise), so no tracker that sees only the head's depth can tell it from motion. Its RMS
    is therefore a floor on the translation error of any such tracker whose reference is
    taken over the first ``reference_frames`` frames, whatever else it does.

    Parameters
    ----------
    profile : SensorProfile
        Its ``correlated_fraction``, axial sigma, ``field_length_px``, time constant and frame
        period are used.
    u_px, v_px : (n,) int
        The pixels (column, row) the head covers.
    z_m : (n,) float
        Their depth, metres (for the axial sigma, frontal incidence).
    r_rel : (n,) float or float
        Their normalised image radius (0 centre, 1 corner).
    n_frames, reference_frames, trials, seed : int
        Frames a run, frames the reference averages, runs, random seed.
    """
    u = np.asarray(u_px, dtype=np.intp)
    v = np.asarray(v_px, dtype=np.intp)
    if u.shape != v.shape or u.ndim != 1 or u.size == 0:
        raise ValueError(
            f"u_px and v_px must be equal non-empty 1-D arrays, got {u.shape}, {v.shape}"
        )
    if not 0 < reference_frames < n_frames:
        raise ValueError(
            f"need 0 < reference_frames < n_frames, got {reference_frames}, {n_frames}"
        )
    c = profile.correlated_fraction
    if c == 0.0 or profile.axial_scale == 0.0:
        return 0.0
    sigma_c = profile.axial_sigma_m(z_m, 0.0, r_rel) * np.sqrt(c)
    rng = np.random.default_rng([int(seed), 0x464C])
    ms = []
    for _ in range(trials):
        field = SmoothField(rng, profile.field_length_px, profile.field_time_constant_s)
        mean = np.empty(n_frames)
        for k in range(n_frames):
            field.step(rng, profile.frame_period_s)
            mean[k] = np.mean(sigma_c * field.at(u, v))
        ms.append(np.mean((mean[reference_frames:] - mean[:reference_frames].mean()) ** 2))
    return float(np.sqrt(np.mean(ms)))
