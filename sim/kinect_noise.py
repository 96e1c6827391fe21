"""Kinect v2 (time-of-flight) depth error model from the literature: its parameters, their
sources and the three named profiles.

``SensorProfile`` names every parameter; ``sensor_profile(name)`` gives the three named ones
(``ideal``, ``nominal``, ``harsh``); ``KinectV2Model`` (``sim.kinect_v2_model``) turns a profile
into per-frame depth errors, with the smooth random fields of ``sim.kinect_fields``, and is what
``sim.kinect.DepthRenderer`` uses when it is given a profile (or a profile name) instead of the
older i.i.d. ``KinectNoise``.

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
