"""Kinect v2 (time-of-flight) depth error model from the literature, applied to ray-cast depth.

``SensorProfile`` names every parameter; ``sensor_profile(name)`` gives the three named ones
(``ideal``, ``nominal``, ``harsh``); ``KinectV2Model`` turns a profile into per-frame depth
errors and is what ``sim.kinect.DepthRenderer`` uses when it is given a profile (or a profile
name) instead of the older i.i.d. ``KinectNoise``.

Effects modelled, per valid pixel of true depth ``z`` (m), incidence angle ``theta`` (between
the surface normal and the ray) and normalised distance ``r`` from the image centre (1 at a
corner):

* **Axial noise** (Fankhauser et al. 2015, "Kinect v2 for mobile robot navigation: evaluation
  and modeling", ICAR): an empirical model in distance and surface angle,
  ``sigma_z = a0 + a1 z + a2 z^2 + c z^1.5 theta^2 / (pi/2 - theta)^2`` (mm, z in m). The
  coefficients used in ``nominal`` (a0, a1, a2, c) = (1.5, -0.5, 0.3, 0.1) are those we recall
  from that paper's fit; the search corpus available here held only its abstract (which does
  confirm a model in "the measurement distance, the angle of the observed surface"), so they
  are labelled *recalled, not re-checked*. They give 1.30 mm at 0.7 m, 1.30 mm at 1.0 m,
  1.33 mm at 1.2 m and 1.43 mm at 1.5 m for a frontal surface, and +0.4 mm at 60 deg at 1 m.
* **Growth toward the image border**: Corti et al. 2016 ("A metrological characterization of
  the Kinect V2 time-of-flight camera", Robotics and Autonomous Systems; quoted from its
  highlights: "the casual uncertainty increases with the depth and the radial coordinate") and
  Lachat et al. 2015 ("First experiences with Kinect v2 sensor for close range 3D modelling",
  ISPRS Archives XL-5/W4; standard deviation maps that rise toward the corners). Modelled as
  ``sigma *= 1 + radial_gain r^2``; the gain is our assumption (no figure re-checked).
* **Lateral noise**: Fankhauser et al. 2015 also model lateral noise, roughly constant in
  pixels; we jitter where each pixel samples the surface by ``lateral_px`` (Gaussian, pixels),
  applied as ``z += grad(z) . (du, dv)`` on smooth surface (assumed value, ~0.5 px).
* **Flying pixels**: at depth discontinuities a ToF pixel integrates light from foreground and
  background and reports a depth in between (Sarbolandi et al. 2015, "Kinect range sensing:
  structured-light versus time-of-flight Kinect", CVIU, which lists flying pixels among the
  ToF error sources it measures; also Wasenmüller & Stricker 2016, whose abstract names flying
  pixels and multipath). A pixel whose 3 x 3 neighbourhood spans more than ``edge_jump_m`` of
  depth becomes, with probability ``flying_pixel_prob``, a mix ``z_fg + a (z_bg - z_fg)``,
  ``a ~ U(0, 1)``; the others keep their depth or are dropped (``edge_drop_prob``, the
  driver's own edge filter). Pixels next to no return at all (a silhouette against empty
  space) can only be dropped.
* **Wiggling**: the systematic depth error of continuous-wave ToF that oscillates with distance
  (Sarbolandi et al. 2015; Lachat et al. 2015; Corti et al. 2016, quoted from its highlights:
  "the systematic uncertainty follows a harmonic trend called wiggling error"), a few mm.
  Modelled as ``bias(z) = A sin(2 pi z / P + phi)``. Period ``P`` = 0.47 m is derived, not
  quoted: the Kinect v2's 80 MHz modulation has a 1.87 m unambiguous range and the dominant
  wiggling of four-phase sampling of a non-sinusoidal signal has a quarter of that period.
* **Correlated noise**: a fraction ``correlated_fraction`` of the axial variance is a smooth
  random field in the image (Gaussian correlation of ``field_length_px``) that decorrelates in
  time with time constant ``field_time_constant_s``; the rest is white per frame. Averaging
  frames therefore does not remove it. No source we could read gives such a field: Lachat et
  al. 2015 and Corti et al. 2016 (highlights: "the temperature of the Kinect V2 has an
  influence in the distance measurement") and Wasenmüller & Stricker 2016 report temperature
  drift, a slow (minutes, warm-up) offset of the whole image that pre-heating removes, not a
  head-sized pattern changing within seconds. What bounds the share is the gain of averaging
  frames: a Kinect v2 study of sandbox models (Monitoring Volcanic and Tectonic Sandbox
  Analogue Models Using the Kinect v2 Sensor, abstract) gives ~1.0 mm precision from one image
  and "as low as 0.5 mm" from ">= 5 consecutive images", i.e. ``c + (1 - c) / N <= 0.25``:
  ``c <= 0.06`` for N = 5, ``c <= 0.17`` for N = 10. The profiles keep 5 % (nominal) and 15 %
  (harsh, the loosest reading). Until 2026-12-16 they had 30 % and 50 %, assumed: that field
  alone, fixed in the image, moved the tracked head 0.6-1.0 mm RMS (tests/bench/
  head_tracking.py, every method alike), more than any source supports. The field's length
  (24 px) and time constants (2 s, 5 s) remain assumptions.
* **Short-range spatial correlation**: a real Kinect v2 frame's per-pixel noise is not
  independent from pixel to pixel. On a flat wall at 1.43 m of a public Kinect v2 recording (a
  seated person; residuals of a 2nd-order surface fit): std 1.32-1.43 mm, correlation
  0.70-0.72 at 1 px, 0.42-0.47 at 2 px, 0.18-0.24 at 3 px, alike along rows and columns, and
  an 8 x 8 block mean with std 0.68-0.74 mm where independent pixels would give 0.16-0.18
  (measured by the project, not from a paper; one frame cannot tell temporal noise from a
  fixed pattern). Modelled on the per-frame part of the axial noise (the ``1 -
  correlated_fraction`` not in the slow field): a share ``short_fraction`` is white noise
  filtered by a normalised ``short_kernel_px``-wide box (its autocorrelation falls linearly to
  0 at that lag), a share ``mid_fraction`` white noise filtered by a normalised Gaussian of
  ``mid_length_px`` (the block means' spread), the rest stays white; every share is new each
  frame, so it averages out over frames as white noise does and leaves the temporal bound
  below untouched. The shares (nominal: box of 3 px, 78 % short, 22 % mid of 8 px; harsh
  80 % / 20 % beside its larger slow share) were fitted to the figures above by the
  measurement of ``tests/sim/test_kinect_noise.py`` (nominal, 12 frames: 1.40 mm, 0.705 /
  0.45 / 0.195, block 0.725 mm; harsh 1.5 times the lengths, the same correlations).
* **IR absorption (dark hair)**: pixels on IR-absorbing triangles return little light; they are
  missing with probability ``hair_hole_prob`` (in clumps: a second smooth field decides) and
  the rest have ``hair_sigma_gain`` times the noise. Values assumed; Sarbolandi et al. 2015 and
  Wasenmüller & Stricker 2016 report depth errors that depend on the surface's reflectivity.
* Incidence cut-off (``max_incidence_deg``), random dropouts, the Kinect v2's 0.5-4.5 m range,
  quantisation to 1 mm.

All lengths in metres unless a name says otherwise; depth images are (H, W).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.special import ndtri

#: Named profiles, see ``sensor_profile``.
PROFILE_NAMES = ("ideal", "nominal", "harsh")


@dataclass(frozen=True)
class SensorProfile:
    """Every parameter of the Kinect v2 error model (see the module docstring for sources).

    Attributes
    ----------
    name : str
        Label.
    axial_mm : tuple of 3 float
        (a0, a1, a2): frontal axial sigma ``a0 + a1 z + a2 z^2`` in mm, z in m.
    incidence_mm : float
        c: the incidence term ``c z^1.5 theta^2 / (pi/2 - theta)^2`` in mm.
    axial_scale : float
        Factor on the whole axial sigma (1 = the literature's fit).
    radial_gain : float
        Axial sigma grows by ``1 + radial_gain r^2`` toward the corners (r = 1 at a corner).
    lateral_px : float
        Standard deviation (pixels) of where a pixel samples the surface.
    correlated_fraction : float
        Fraction (0..1) of the axial variance in the slowly varying field.
    field_length_px : float
        Correlation length (pixels) of that field.
    short_fraction : float
        Share (0..1) of the per-frame (not slowly correlated) variance filtered by a box of
        ``short_kernel_px`` pixels: correlation ``1 - lag / short_kernel_px`` along rows and
        columns.
    short_kernel_px : int
        Width (pixels) of that box.
    mid_fraction : float
        Share (0..1, with ``short_fraction`` at most 1) of the per-frame variance filtered by
        a Gaussian of standard deviation ``mid_length_px``; the rest of it is white.
    mid_length_px : float
        That Gaussian's standard deviation (pixels).
    field_time_constant_s : float
        Its correlation in time is ``exp(-dt / field_time_constant_s)``.
    frame_period_s : float
        Time between successive ``render`` calls (Kinect v2: 1/30 s).
    wiggle_amplitude_m, wiggle_period_m, wiggle_phase_rad : float
        Systematic bias ``A sin(2 pi z / P + phi)``.
    edge_jump_m : float
        A 3 x 3 neighbourhood spanning more depth than this is a depth edge.
    flying_pixel_prob : float
        Probability that a depth-edge pixel reports a mixed (flying) depth.
    edge_drop_prob : float
        Probability that a depth-edge or silhouette pixel that does not fly is dropped.
    max_incidence_deg : float
        Pixels seen at a larger incidence angle return no depth.
    dropout_prob : float
        Probability that any valid pixel is missing.
    hair_hole_prob : float
        Probability that a pixel on an IR-absorbing triangle (hair) is missing.
    hair_sigma_gain : float
        Axial noise factor on IR-absorbing pixels that do return.
    hair_albedo : float
        IR albedo of absorbing triangles in the IR image.
    min_range_m, max_range_m : float
        Depth outside this range reads 0 (Kinect v2: 0.5-4.5 m).
    ir_noise_rel : float
        Relative Gaussian noise of the IR amplitude.
    head_distance_m : float
        Scene hint, not used by the renderer: camera-to-head distance this profile stands for.
    head_yaw_deg : float
        Scene hint: head turned this far from facing the camera (poor incidence on the scalp).
    hair : bool
        Scene hint: the head should carry IR-absorbing hair.
    """

    name: str = "custom"
    axial_mm: tuple[float, float, float] = (1.5, -0.5, 0.3)
    incidence_mm: float = 0.1
    axial_scale: float = 1.0
    radial_gain: float = 0.3
    lateral_px: float = 0.5
    correlated_fraction: float = 0.05
    field_length_px: float = 24.0
    short_fraction: float = 0.78
    short_kernel_px: int = 3
    mid_fraction: float = 0.22
    mid_length_px: float = 8.0
    field_time_constant_s: float = 2.0
    frame_period_s: float = 1.0 / 30.0
    wiggle_amplitude_m: float = 0.002
    wiggle_period_m: float = 0.47
    wiggle_phase_rad: float = 0.0
    edge_jump_m: float = 0.02
    flying_pixel_prob: float = 0.5
    edge_drop_prob: float = 0.5
    max_incidence_deg: float = 80.0
    dropout_prob: float = 0.001
    hair_hole_prob: float = 0.4
    hair_sigma_gain: float = 2.0
    hair_albedo: float = 0.05
    min_range_m: float = 0.5
    max_range_m: float = 4.5
    ir_noise_rel: float = 0.01
    head_distance_m: float = 1.0
    head_yaw_deg: float = 0.0
    hair: bool = True

    def __post_init__(self) -> None:
        for name in (
            "correlated_fraction",
            "short_fraction",
            "mid_fraction",
            "flying_pixel_prob",
            "edge_drop_prob",
            "dropout_prob",
            "hair_hole_prob",
        ):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        if self.short_fraction + self.mid_fraction > 1.0 + 1e-9:
            raise ValueError(
                "short_fraction + mid_fraction must be at most 1, got "
                f"{self.short_fraction} + {self.mid_fraction}"
            )
        if int(self.short_kernel_px) != self.short_kernel_px or self.short_kernel_px < 1:
            raise ValueError(f"short_kernel_px must be an integer >= 1, got {self.short_kernel_px}")
        if not self.mid_length_px > 0.0:
            raise ValueError(f"mid_length_px must be > 0, got {self.mid_length_px}")
        if len(self.axial_mm) != 3:
            raise ValueError(f"axial_mm must have 3 coefficients, got {self.axial_mm}")
        for name in ("field_length_px", "field_time_constant_s", "frame_period_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 < self.max_incidence_deg <= 90.0:
            raise ValueError(f"max_incidence_deg must be in (0, 90], got {self.max_incidence_deg}")

    def axial_sigma_m(
        self, z_m: np.ndarray, theta_rad: np.ndarray | float = 0.0, r_rel: np.ndarray | float = 0.0
    ) -> np.ndarray:
        """Axial noise standard deviation (m) at depth ``z_m`` (m), incidence ``theta_rad`` and
        normalised image radius ``r_rel`` (0 at the centre, 1 at a corner); any shapes that
        broadcast. The white and correlated parts together have this sigma."""
        z = np.asarray(z_m, dtype=np.float64)
        a0, a1, a2 = self.axial_mm
        theta = np.minimum(np.asarray(theta_rad, dtype=np.float64), np.radians(89.0))
        s_mm = a0 + a1 * z + a2 * z * z
        s_mm = s_mm + self.incidence_mm * z**1.5 * theta**2 / (0.5 * np.pi - theta) ** 2
        s_mm = s_mm * (1.0 + self.radial_gain * np.asarray(r_rel) ** 2)
        return 1e-3 * self.axial_scale * np.maximum(s_mm, 0.0)

    def wiggle_m(self, z_m: np.ndarray) -> np.ndarray:
        """Systematic depth bias (m) at true depth ``z_m`` (m): measured = true + bias."""
        z = np.asarray(z_m, dtype=np.float64)
        return self.wiggle_amplitude_m * np.sin(
            2.0 * np.pi * z / self.wiggle_period_m + self.wiggle_phase_rad
        )

    def with_(self, **changes) -> SensorProfile:
        """A copy with some parameters changed (``dataclasses.replace``)."""
        return replace(self, **changes)


_IDEAL = SensorProfile(
    name="ideal",
    axial_mm=(0.0, 0.0, 0.0),
    incidence_mm=0.0,
    radial_gain=0.0,
    lateral_px=0.0,
    correlated_fraction=0.0,
    short_fraction=0.0,
    mid_fraction=0.0,
    wiggle_amplitude_m=0.0,
    flying_pixel_prob=0.0,
    edge_drop_prob=0.0,
    max_incidence_deg=90.0,
    dropout_prob=0.0,
    hair_hole_prob=0.0,
    hair_sigma_gain=1.0,
    ir_noise_rel=0.0,
    head_distance_m=1.0,
    hair=False,
)

#: The literature's Kinect v2 at 0.7-1.2 m: Fankhauser's fit, 2 mm wiggling, 5 % correlated,
#: the short-range spatial correlation of a real frame (the dataclass's defaults).
_NOMINAL = SensorProfile(name="nominal", head_distance_m=1.0, head_yaw_deg=0.0, hair=True)

#: The worse end: noisier unit and border (x1.5 sigma, radial gain 0.6), 15 % of the variance
#: correlated and slower, 4 mm wiggling, more flying pixels and hair holes, 1.5 m, head turned.
_HARSH = SensorProfile(
    name="harsh",
    axial_scale=1.5,
    radial_gain=0.6,
    lateral_px=0.8,
    correlated_fraction=0.15,
    # The same spatial structure with the larger slow share in it.
    short_fraction=0.80,
    mid_fraction=0.20,
    field_time_constant_s=5.0,
    wiggle_amplitude_m=0.004,
    flying_pixel_prob=0.8,
    edge_drop_prob=0.3,
    max_incidence_deg=75.0,
    dropout_prob=0.005,
    hair_hole_prob=0.85,
    hair_sigma_gain=3.0,
    ir_noise_rel=0.03,
    head_distance_m=1.5,
    head_yaw_deg=35.0,
    hair=True,
)

_PROFILES = {"ideal": _IDEAL, "nominal": _NOMINAL, "harsh": _HARSH}


def sensor_profile(name: str) -> SensorProfile:
    """The named profile: ``"ideal"`` (exact depth, 1 mm quantisation and range only),
    ``"nominal"`` (the literature's Kinect v2 at 0.7-1.2 m), ``"harsh"`` (the worse end).

    Raises
    ------
    ValueError
        For an unknown name.
    """
    key = str(name).lower()
    if key not in _PROFILES:
        raise ValueError(f"unknown sensor profile {name!r}; known: {list(PROFILE_NAMES)}")
    return _PROFILES[key]


def profile_table() -> list[dict]:
    """Every named profile's parameters, as dicts (for reports and the README)."""
    return [{f.name: getattr(p, f.name) for f in fields(p)} for p in _PROFILES.values()]


class _SmoothField:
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
        field = _SmoothField(rng, profile.field_length_px, profile.field_time_constant_s)
        mean = np.empty(n_frames)
        for k in range(n_frames):
            field.step(rng, profile.frame_period_s)
            mean[k] = np.mean(sigma_c * field.at(u, v))
        ms.append(np.mean((mean[reference_frames:] - mean[:reference_frames].mean()) ** 2))
    return float(np.sqrt(np.mean(ms)))


_KERNEL_3X3 = np.ones((3, 3), dtype=np.uint8)


class KinectV2Model:
    """Per-frame application of a ``SensorProfile`` to ray-cast depth.

    Parameters
    ----------
    profile : SensorProfile
        The error model.
    width, height, cx, cy : image size and principal point (pixels), for the radial term.
    seed : int
        Seeds the correlated fields; per-frame white noise comes from the caller's generator.
    """

    def __init__(
        self, profile: SensorProfile, width: int, height: int, cx: float, cy: float, seed: int = 0
    ) -> None:
        self.profile = profile
        rng = np.random.default_rng([int(seed), 0x6B32])
        self._depth_field = _SmoothField(
            rng, profile.field_length_px, profile.field_time_constant_s
        )
        # Hair holes come in clumps of a few pixels that change over about half a second.
        self._hair_field = _SmoothField(rng, 4.0, 0.5, k=64)
        # Kernels of the per-frame spatial noise, each normalised to unit output variance
        # (sum of squares 1 along each axis of the separable 2-D filter).
        box = np.ones(int(profile.short_kernel_px), dtype=np.float32)
        if len(box) % 2 == 0:  # an even box as an odd kernel with half taps at its ends
            box = np.concatenate([[0.5], box[1:], [0.5]]).astype(np.float32)
        self._short_kernel = box / np.float32(np.sqrt((box**2).sum()))
        # The mid-range field is made on a coarser grid (see _mid_field): a step of half its
        # length keeps two coarse samples a standard deviation.
        self._mid_step = f = max(1, int(profile.mid_length_px // 2))
        length = profile.mid_length_px / f
        reach = int(np.ceil(3.0 * length))
        g = np.exp(-0.5 * (np.arange(-reach, reach + 1) / length) ** 2)
        g /= np.sqrt((g**2).sum())
        self._mid_kernel = g.astype(np.float32)
        # Bilinear interpolation at fraction t between two coarse samples of correlation rho
        # has variance (1 - t)^2 + t^2 + 2 t (1 - t) rho, per axis (the field is separable).
        rho = float((g[1:] * g[:-1]).sum())

        def axis_std(n: int) -> np.ndarray:
            src = (np.arange(f, f + n) + 0.5) / f - 0.5  # cv2's source coordinate of each
            t = src - np.floor(src)
            return np.sqrt((1 - t) ** 2 + t**2 + 2 * t * (1 - t) * rho).astype(np.float32)

        self._mid_std_u, self._mid_std_v = axis_std(width), axis_std(height)
        u, v = np.meshgrid(np.arange(width), np.arange(height))
        corner2 = cx**2 + cy**2
        self._r2 = (((u - cx) ** 2 + (v - cy) ** 2) / corner2).astype(np.float64)

    def depth_mm(
        self,
        truth_m: np.ndarray,
        hit: np.ndarray,
        cos_inc: np.ndarray,
        absorbing: np.ndarray | None,
        box: tuple[int, int, int, int],
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Measured depth for one frame's rectangle.

        Parameters
        ----------
        truth_m : (h, w) float
            True depth (m) of the nearest hit, 0 where nothing was hit.
        hit : (h, w) bool
            Pixels that hit a surface.
        cos_inc : (h, w) float
            |cos| of the incidence angle.
        absorbing : (h, w) bool or None
            Pixels on IR-absorbing triangles.
        box : (u0, u1, v0, v1)
            Where the rectangle lies in the image (exclusive ends).
        rng : numpy Generator
            This frame's generator.

        Returns
        -------
        (h, w) uint16
            Depth in mm, 0 = no measurement.

        The terms that depend on the true scene alone (incidence cut, depth edges, lateral
        gradients, sigma, wiggling) are kept from the previous frame where its inputs did not
        change (a static room fills most of a clinic frame: recomputing them there cost
        ~20 ms a frame) and recomputed over the bounding rectangle of what changed; the random
        terms are drawn densely over the rectangle.
        """
        p = self.profile
        dt = p.frame_period_s
        self._depth_field.step(rng, dt)
        self._hair_field.step(rng, dt)
        out = np.zeros(truth_m.shape, dtype=np.uint16)
        if not hit.any():
            return out
        t = self._terms_cached(truth_m, hit, cos_inc, absorbing, box)
        u0, u1, v0, v1 = box
        shape = truth_m.shape
        z = t["zw"].copy()  # true depth + wiggling

        # Lateral jitter on smooth surface: z moves along its image gradient.
        # grad . (du, dv) with du, dv ~ N(0, lateral_px^2): one normal times lateral |grad|.
        if p.lateral_px > 0.0:
            z += t["glat"] * rng.standard_normal(shape, dtype=np.float32)

        # Flying pixels between foreground and background; the rest of the edge may drop.
        valid = t["valid"].copy()
        if p.flying_pixel_prob > 0.0 or p.edge_drop_prob > 0.0:
            k = t["edge_index"]
            if len(k):
                edge, sil = t["edge"].ravel()[k], t["silhouette"].ravel()[k]
                draw = rng.random((2, len(k)))
                fly = edge & (draw[0] < p.flying_pixel_prob)
                # Edge pixels that do not fly drop with p_drop: the part of [p_fly, 1) below
                # p_fly + (1 - p_fly) p_drop; silhouette pixels cannot fly, their draw is the
                # other.
                cut = p.flying_pixel_prob + (1.0 - p.flying_pixel_prob) * p.edge_drop_prob
                drop = (edge & ~fly & (draw[0] < cut)) | (sil & (draw[1] < p.edge_drop_prob))
                lo, hi, zt = t["lo"].ravel()[k], t["hi"].ravel()[k], truth_m.ravel()[k]
                zf = z.ravel()
                zf[k[fly]] += lo[fly] + draw[1][fly] * (hi[fly] - lo[fly]) - zt[fly]
                vf = valid.ravel()
                vf[k] = (vf[k] & ~drop) | fly

        # Axial noise: correlated field + per-frame spatial noise, sigma cached.
        if p.axial_scale > 0.0 and t["any_sigma"]:
            c = p.correlated_fraction
            noise = np.sqrt(1.0 - c) * self._frame_noise_dense(shape, rng)
            if c > 0.0:
                noise += np.float32(np.sqrt(c)) * self._depth_field.window(u0, u1, v0, v1)
            z += t["sigma"] * noise

        # Holes: hair (clumped), random dropouts, range.
        ab = t["absorbing_index"]
        if ab is not None and p.hair_hole_prob > 0.0 and len(ab):
            vv, uu = np.unravel_index(ab, shape)
            field = self._hair_field.at(uu + u0, vv + v0)
            mix = 0.6 * field + 0.8 * rng.standard_normal(len(ab))
            valid.ravel()[ab[mix < ndtri(min(p.hair_hole_prob, 1.0 - 1e-12))]] = False
        if p.dropout_prob > 0.0:
            # Each pixel missing with dropout_prob: their number, then which (with repeats,
            # negligible at these rates); a uniform draw per pixel cost ~1 ms a full frame.
            size = valid.size
            valid.ravel()[rng.integers(0, size, rng.binomial(size, p.dropout_prob))] = False
        valid &= (z >= p.min_range_m) & (z <= p.max_range_m)
        z *= 1000.0
        np.rint(z, out=z)
        z[~valid] = 0.0
        return z.astype(np.uint16)

    def _terms_cached(self, truth_m, hit, cos_inc, absorbing, box) -> dict:
        """``_terms`` of the rectangle, reusing the previous frame's where nothing changed."""
        prev = getattr(self, "_cache", None)
        same = (
            prev is not None
            and prev["box"] == tuple(box)
            and (absorbing is None) == (prev["absorbing_in"] is None)
        )
        if same:
            changed = (truth_m != prev["truth_in"]) | (hit != prev["hit_in"])
            changed |= cos_inc != prev["cos_in"]
            if absorbing is not None:
                changed |= absorbing != prev["absorbing_in"]
            rows = np.nonzero(changed.any(axis=1))[0]
            if len(rows) == 0:
                return prev
            cols = np.nonzero(changed.any(axis=0))[0]
            h, w = truth_m.shape
            # Terms change within 1 px of a changed input; they need 1 px more of context.
            r0, r1 = max(rows[0] - 1, 0), min(rows[-1] + 2, h)
            c0, c1 = max(cols[0] - 1, 0), min(cols[-1] + 2, w)
            if (r1 - r0) * (c1 - c0) < 0.7 * h * w:
                e0, e1 = max(r0 - 1, 0), min(r1 + 1, h)
                f0, f1 = max(c0 - 1, 0), min(c1 + 1, w)
                u0, _, v0, _ = box
                sub = self._terms(
                    truth_m[e0:e1, f0:f1],
                    hit[e0:e1, f0:f1],
                    cos_inc[e0:e1, f0:f1],
                    None if absorbing is None else absorbing[e0:e1, f0:f1],
                    (u0 + f0, v0 + e0),
                )
                inner = (slice(r0 - e0, r1 - e0), slice(c0 - f0, c1 - f0))
                for key in ("zw", "glat", "valid", "edge", "silhouette", "lo", "hi", "sigma"):
                    prev[key][r0:r1, c0:c1] = sub[key][inner]
                for key, arr in (("truth_in", truth_m), ("hit_in", hit), ("cos_in", cos_inc)):
                    prev[key][r0:r1, c0:c1] = arr[r0:r1, c0:c1]
                if absorbing is not None:
                    prev["absorbing_in"][r0:r1, c0:c1] = absorbing[r0:r1, c0:c1]
                self._index(prev, absorbing is not None)
                return prev
        u0, _, v0, _ = box
        terms = self._terms(truth_m, hit, cos_inc, absorbing, (u0, v0))
        terms |= {
            "box": tuple(box),
            "truth_in": truth_m.copy(),
            "hit_in": hit.copy(),
            "cos_in": cos_inc.copy(),
            "absorbing_in": None if absorbing is None else absorbing.copy(),
        }
        self._index(terms, absorbing is not None)
        self._cache = terms
        return terms

    def _index(self, terms: dict, has_absorbing: bool) -> None:
        terms["edge_index"] = np.flatnonzero(terms["edge"] | terms["silhouette"])
        terms["any_sigma"] = bool(np.any(terms["sigma"] > 0.0))
        if has_absorbing:
            terms["absorbing_index"] = np.flatnonzero(terms["absorbing_in"] & terms["hit_in"])
        else:
            terms["absorbing_index"] = None

    def _terms(self, truth_m, hit, cos_inc, absorbing, origin) -> dict:
        """Dense terms of a rectangle (at image pixel ``origin`` = (u0, v0)) that depend on the
        true scene only: ``zw`` true depth + wiggling (float64, m), ``glat`` the lateral
        jitter's depth sigma, ``lateral_px`` times the depth's image gradient norm on smooth
        surface (0 elsewhere, m), ``valid`` hit and inside the
        incidence cut, ``edge``/``silhouette`` depth-edge and next-to-nothing pixels, ``lo``/
        ``hi`` their 3 x 3 depth range, ``sigma`` the axial sigma (m, 0 where no hit)."""
        import cv2

        p = self.profile
        h, w = truth_m.shape
        zt = np.where(hit, truth_m, 0.0).astype(np.float64)
        valid = hit.copy()
        if p.max_incidence_deg < 90.0:
            valid &= cos_inc >= np.cos(np.radians(p.max_incidence_deg))
        t32 = truth_m.astype(np.float32)
        hi = cv2.dilate(np.where(hit, t32, np.float32(-1e9)), _KERNEL_3X3)
        lo = cv2.erode(np.where(hit, t32, np.float32(1e9)), _KERNEL_3X3)
        edge = hit & ((hi - lo) > p.edge_jump_m)
        silhouette = hit & ~edge & (cv2.dilate((~hit).view(np.uint8), _KERNEL_3X3) > 0)
        glat = np.zeros((h, w), dtype=np.float32)
        if p.lateral_px > 0.0:
            zp = np.pad(np.where(hit, truth_m, np.nan), 1, constant_values=np.nan)
            du = 0.5 * (zp[1:-1, 2:] - zp[1:-1, :-2])
            dv = 0.5 * (zp[2:, 1:-1] - zp[:-2, 1:-1])
            smooth = hit & ~edge & np.isfinite(du) & np.isfinite(dv)
            glat[smooth] = p.lateral_px * np.hypot(du[smooth], dv[smooth])
        theta = np.arccos(np.clip(cos_inc, 0.0, 1.0))
        u0, v0 = origin
        r_rel = np.sqrt(self._r2[v0 : v0 + h, u0 : u0 + w])
        sigma = p.axial_sigma_m(zt, theta, r_rel)
        if absorbing is not None and p.hair_sigma_gain != 1.0:
            sigma = np.where(absorbing, sigma * p.hair_sigma_gain, sigma)
        sigma = np.where(hit, sigma, 0.0).astype(np.float32)
        zw = zt + (p.wiggle_m(zt) if p.wiggle_amplitude_m != 0.0 else 0.0)
        return {
            "zw": zw,
            "glat": glat,
            "valid": valid,
            "edge": edge,
            "silhouette": silhouette,
            "lo": lo,
            "hi": hi,
            "sigma": sigma,
        }

    def _frame_noise_dense(self, shape, rng: np.random.Generator) -> np.ndarray:
        """Unit-variance per-frame noise (h, w) float32 over a rectangle: the profile's
        short-range (box) and mid-range (Gaussian) filtered shares plus white. Fields are drawn
        on the rectangle padded by the kernels' reach, so every pixel's variance is exactly 1
        (no border effect)."""
        import cv2

        p = self.profile
        s, m = p.short_fraction, p.mid_fraction
        white = 1.0 - s - m
        h, w = shape
        noise = np.zeros(shape, dtype=np.float32)
        if white > 1e-12:
            noise += np.float32(np.sqrt(white)) * rng.standard_normal(shape, dtype=np.float32)
        if s > 0.0:
            kernel = self._short_kernel
            pad = len(kernel) // 2
            field = rng.standard_normal((h + 2 * pad, w + 2 * pad), dtype=np.float32)
            field = cv2.sepFilter2D(field, -1, kernel, kernel, borderType=cv2.BORDER_CONSTANT)
            noise += np.float32(np.sqrt(s)) * field[pad : pad + h, pad : pad + w]
        if m > 0.0:
            noise += np.float32(np.sqrt(m)) * self._mid_field(h, w, rng)
        return noise

    def _mid_field(self, h: int, w: int, rng: np.random.Generator) -> np.ndarray:
        """Unit-variance (h, w) float32 white noise through the mid-range Gaussian, made on a
        grid ``_mid_step`` times coarser (the Gaussian ``_mid_step`` times narrower there) and
        interpolated bilinearly, then divided by the interpolation's exact per-pixel standard
        deviation. At full resolution the 49-tap filter and its random numbers cost ~5 ms a
        full frame; coarse, a tenth of that."""
        import cv2

        f, kernel = self._mid_step, self._mid_kernel
        pad = len(kernel) // 2
        hl, wl = h // f + 3, w // f + 3  # one coarse cell of margin on each side, one spare
        field = rng.standard_normal((hl + 2 * pad, wl + 2 * pad), dtype=np.float32)
        field = cv2.sepFilter2D(field, -1, kernel, kernel, borderType=cv2.BORDER_CONSTANT)
        field = field[pad : pad + hl, pad : pad + wl]
        if f > 1:
            field = cv2.resize(field, (wl * f, hl * f), interpolation=cv2.INTER_LINEAR)
            field = field[f : f + h, f : f + w]
            field /= self._mid_std_v[:h, None] * self._mid_std_u[None, :w]
        return field

    def ir(
        self,
        truth_m: np.ndarray,
        hit: np.ndarray,
        cos_inc: np.ndarray,
        albedo: np.ndarray,
        absorbing: np.ndarray | None,
        gain: float,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """IR amplitude (h, w) uint16: ``gain * albedo * cos / z^2``, hair at ``hair_albedo``."""
        a = albedo if absorbing is None else np.where(absorbing, self.profile.hair_albedo, albedo)
        amp = gain * a[hit] * cos_inc[hit] / truth_m[hit] ** 2
        if self.profile.ir_noise_rel > 0.0:
            amp = amp * (1.0 + self.profile.ir_noise_rel * rng.standard_normal(amp.size))
        out = np.zeros(truth_m.shape, dtype=np.uint16)
        out[hit] = np.clip(np.rint(amp), 0, 65535).astype(np.uint16)
        return out
