"""A time-of-flight camera's per-device depth correction: the fitted curve, its file, its
application to frames. The camera applies it; the calibrator fits it
(``services/calibrator/depth_correction.py``).

A ToF camera's depth has a systematic error that depends on distance (the "wiggling" of
continuous-wave ToF). :class:`DepthCorrection` holds the fitted bias ``b(z) = measured - true``
(a cubic B-spline of the true depth over the calibrated range), is saved as its own JSON file
(with the camera id) and applies itself to uint16 millimetre frames through a lookup table
(:meth:`DepthCorrection.apply_mm`: one table lookup per pixel).

Outside the calibrated range (true depths ``[z_min_m, z_max_m]``) nothing is extrapolated:
:meth:`DepthCorrection.bias_m` refuses (ValueError), and the frame correction follows
``outside``: ``"clamp"`` (default: the bias at the nearer end of the range is used, so the
correction is continuous at the range's ends), ``"raw"`` (the pixel is left as measured) or
``"drop"`` (the pixel becomes 0, no measurement).

Rounding: a corrected depth must go back into whole millimetres. Rounding ``m - c(m)`` to the
nearest mm would bias it by up to 0.5 mm, the same bias for every pixel at that depth (the
correction varies slowly with depth, so the sensor's noise does not dither it away). The
table therefore has 16 rows, one per cell of a 4 x 4 ordered-dither (Bayer) pattern fixed in
the image: the pixel at (u, v) is rounded against the threshold of cell (u % 4, v % 4), and
any 4 x 4 patch averages to the unrounded correction within 1/32 mm.

All depths in metres unless a name says ``_mm``; images are (H, W).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

FORMAT = "tmsbot-depth-correction"
FORMAT_VERSION = 1

Outside = Literal["clamp", "raw", "drop"]
OUTSIDE_POLICIES = ("clamp", "raw", "drop")

#: 4 x 4 Bayer matrix: rounding thresholds (k + 0.5) / 16 in an order that spreads them.
_BAYER4 = np.array([[0, 8, 2, 10], [12, 4, 14, 6], [3, 11, 1, 9], [15, 7, 13, 5]])
DITHER_THRESHOLDS = (_BAYER4.ravel() + 0.5) / 16.0  # (16,), indexed by 4 * (v % 4) + u % 4


def dither_index(height: int, width: int, u0: int = 0, v0: int = 0) -> np.ndarray:
    """(height, width) uint8 dither cell ``4 * ((v0 + v) % 4) + (u0 + u) % 4`` of each pixel of
    a rectangle whose top-left pixel is (u0, v0) in the image."""
    v = (np.arange(v0, v0 + height) % 4)[:, None]
    u = (np.arange(u0, u0 + width) % 4)[None, :]
    return (4 * v + u).astype(np.uint8)


@dataclass(frozen=True)
class DepthCorrection:
    """A fitted depth correction for one camera.

    Attributes
    ----------
    camera_id : str
        The camera it was fitted for (``CameraIntrinsics.camera_id``).
    z_min_m, z_max_m : float
        Calibrated range of true depth (m); nothing is extrapolated beyond it.
    knots_m : (n + 4,) float
        Knot vector of the cubic B-spline of the bias (m).
    coef_m : (n,) float
        Its coefficients (m).
    outside : "clamp", "raw" or "drop"
        What :meth:`correct_m` and :meth:`apply_mm` do beyond the range (module docstring).
    fit : dict
        Fit figures (samples, views, residuals before and after, mm), for the report.
    source : str
        Where the samples came from (free text).
    """

    camera_id: str
    z_min_m: float
    z_max_m: float
    knots_m: np.ndarray
    coef_m: np.ndarray
    outside: Outside = "clamp"
    fit: dict = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        if not 0.0 < self.z_min_m < self.z_max_m:
            raise ValueError(f"need 0 < z_min_m < z_max_m, got {self.z_min_m}, {self.z_max_m}")
        if self.outside not in OUTSIDE_POLICIES:
            raise ValueError(f"outside must be one of {OUTSIDE_POLICIES}, got {self.outside!r}")
        t = np.asarray(self.knots_m, dtype=np.float64)
        c = np.asarray(self.coef_m, dtype=np.float64)
        if t.ndim != 1 or c.ndim != 1 or len(t) != len(c) + 4:
            raise ValueError(f"knots_m must be (n + 4,) for coef_m (n,), got {t.shape}, {c.shape}")
        object.__setattr__(self, "knots_m", t)
        object.__setattr__(self, "coef_m", c)

    # ----- the curve --------------------------------------------------------------------------
    def _spline(self):
        from scipy.interpolate import BSpline

        s = self.__dict__.get("_bspline")
        if s is None:
            s = BSpline(self.knots_m, self.coef_m, 3, extrapolate=False)
            object.__setattr__(self, "_bspline", s)
        return s

    def bias_m(self, z_true_m: np.ndarray | float) -> np.ndarray:
        """Systematic error ``measured - true`` (m) at true depth ``z_true_m`` (m), any shape.

        Raises
        ------
        ValueError
            When a depth lies outside ``[z_min_m, z_max_m]`` (no extrapolation).
        """
        z = np.asarray(z_true_m, dtype=np.float64)
        if np.any((z < self.z_min_m) | (z > self.z_max_m)) or not np.all(np.isfinite(z)):
            raise ValueError(
                f"depth outside the calibrated range [{self.z_min_m:.3f}, {self.z_max_m:.3f}] m"
            )
        return self._spline()(z)

    def correct_m(self, measured_m: np.ndarray | float) -> np.ndarray:
        """Corrected depth (m) of measured depths (m), any shape; 0 or NaN stay as they are.

        ``z = m - b(z)`` by fixed-point iteration from ``z = m`` (4 steps: ``|b'|`` is ~0.03 for
        2 mm of wiggling over a 0.47 m period, so the error shrinks 30-fold a step). Beyond the
        calibrated range the ``outside`` policy applies.
        """
        m = np.asarray(measured_m, dtype=np.float64)
        valid = np.isfinite(m) & (m > 0.0)
        z = m.copy()
        s = self._spline()
        for _ in range(4):
            z = np.where(valid, m - s(np.clip(z, self.z_min_m, self.z_max_m)), m)
        out_of_range = valid & ((z < self.z_min_m) | (z > self.z_max_m))
        if self.outside == "raw":
            z = np.where(out_of_range, m, z)
        elif self.outside == "drop":
            z = np.where(out_of_range, 0.0, z)
        return z

    # ----- frames -----------------------------------------------------------------------------
    def lut_mm(self) -> np.ndarray:
        """(16, 65536) uint16: corrected depth (mm) by dither cell and raw depth (mm).

        Row ``i`` rounds ``correct_m(raw) * 1000`` down after adding threshold
        ``DITHER_THRESHOLDS[i]``; raw 0 stays 0; built once (~0.4 s: the camera does it at start),
        2 MB. Applying it costs ~0.1 ms on a 150 x 150 roi, ~1 ms on a whole 512 x 424 image.
        """
        lut = self.__dict__.get("_lut")
        if lut is None:
            raw = np.arange(65536, dtype=np.float64)
            z_mm = self.correct_m(raw * 1e-3) * 1e3
            rows = np.floor(z_mm[None, :] + DITHER_THRESHOLDS[:, None])
            lut = np.clip(rows, 0, 65535).astype(np.uint16)
            lut[:, 0] = 0
            object.__setattr__(self, "_lut", lut)
        return lut

    def apply_mm(self, depth_mm: np.ndarray, u0: int = 0, v0: int = 0) -> np.ndarray:
        """Corrected copy of a uint16 depth image (mm, 0 = no measurement).

        Parameters
        ----------
        depth_mm : (h, w) uint16
            A whole image, or a rectangle of one whose top-left pixel is (u0, v0) (a frame's
            ``roi``), so the dither pattern stays fixed in the image.
        u0, v0 : int
            Where the rectangle lies in the image (pixels).

        Returns
        -------
        (h, w) uint16
        """
        d = np.asarray(depth_mm)
        if d.ndim != 2 or d.dtype != np.uint16:
            raise ValueError(f"depth_mm must be (H, W) uint16, got {d.shape} {d.dtype}")
        key = (d.shape, u0 % 4, v0 % 4)
        cache = self.__dict__.setdefault("_cells", {})
        cells = cache.get(key)
        if cells is None:
            cells = dither_index(d.shape[0], d.shape[1], u0, v0)
            cache.clear()
            cache[key] = cells
        return self.lut_mm()[cells, d]

    def apply_m(self, depth_m: np.ndarray) -> np.ndarray:
        """Corrected copy of a float depth image (m, NaN or 0 = no measurement), any shape:
        linear interpolation of :meth:`correct_m` on a 1 mm grid (the curve is smooth: the
        interpolation error is below a micrometre); float32. ``"drop"`` gives NaN."""
        d = np.asarray(depth_m, dtype=np.float64)
        grid = self.__dict__.get("_grid")
        if grid is None:
            raw = np.arange(65536, dtype=np.float64) * 1e-3
            grid = (raw, self.correct_m(raw))
            object.__setattr__(self, "_grid", grid)
        valid = np.isfinite(d) & (d > 0.0)
        out = np.where(valid, np.interp(d, *grid), d)
        out = np.where(valid & (out == 0.0), np.nan, out)
        return out.astype(np.float32)

    # ----- file -------------------------------------------------------------------------------
    def to_json_obj(self) -> dict:
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "camera_id": self.camera_id,
            "model": "cubic B-spline of the bias (measured - true, m) in true depth (m)",
            "z_min_m": self.z_min_m,
            "z_max_m": self.z_max_m,
            "knots_m": [float(x) for x in self.knots_m],
            "coef_m": [float(x) for x in self.coef_m],
            "outside": self.outside,
            "fit": self.fit,
            "source": self.source,
        }

    @classmethod
    def from_json_obj(cls, obj: dict) -> DepthCorrection:
        if not isinstance(obj, dict) or obj.get("format") != FORMAT:
            got = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
            raise ValueError(f"not a {FORMAT} file (format {got!r})")
        if obj.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"format_version {obj.get('format_version')!r}; this tmsbot reads "
                f"{FORMAT_VERSION} only"
            )
        return cls(
            camera_id=str(obj["camera_id"]),
            z_min_m=float(obj["z_min_m"]),
            z_max_m=float(obj["z_max_m"]),
            knots_m=np.asarray(obj["knots_m"], dtype=np.float64),
            coef_m=np.asarray(obj["coef_m"], dtype=np.float64),
            outside=obj.get("outside", "clamp"),
            fit=dict(obj.get("fit", {})),
            source=str(obj.get("source", "")),
        )

    def with_outside(self, outside: Outside) -> DepthCorrection:
        """The same fit with another out-of-range policy."""
        return DepthCorrection(
            self.camera_id, self.z_min_m, self.z_max_m, self.knots_m, self.coef_m, outside,
            self.fit, self.source,
        )  # fmt: skip


def save(path: Path | str, correction: DepthCorrection) -> Path:
    """Write ``correction`` as JSON (temporary sibling, then renamed); returns the path."""
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(correction.to_json_obj(), indent=1))
    os.replace(tmp, path)
    return path


def load(path: Path | str) -> DepthCorrection:
    """Read a depth-correction file; ValueError when it is not one."""
    path = Path(path).expanduser()
    try:
        obj = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not JSON: {error}") from error
    try:
        return DepthCorrection.from_json_obj(obj)
    except (KeyError, TypeError) as error:
        raise ValueError(f"{path}: incomplete depth-correction file ({error})") from error
