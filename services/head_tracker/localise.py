"""Find the head in a depth image: a depth-relative detection filter, then head hypotheses
checked against a head template (numpy + cv2).

The filter follows Meyer, Gupta, Kim, Kautz, Niebles, "Robust model-based 3D head pose
estimation", ICCV 2015, section 3.1: every candidate pixel is scored by a box sized to the
expected head at its depth, the box's fill minus a penalty from a ring around its sides and
top. What makes it hold on a seated person in a room (issue 28: on a real Kinect v2 frame the
band-based filter picked a patch of wall in the image corner over the head):

- **Background by depth relative to the candidate**, not by membership of the depth band: a
  ring pixel is *background* when it lies more than ``behind_margin_m`` behind the candidate;
  anything nearer (the same surface going on: a wall, a chest; or something in front) means
  the candidate is not an isolated head and costs ``ring_weight``. A wall inside the band
  behind the head is background.
- **Unknown is neither**: a ring pixel that is invalid (the sensor's blank margin, no return)
  costs ``unknown_weight``, one off the image ``border_weight``, both less than a wall and
  more than background, so a patch of wall bordered by them no longer looks isolated and an
  object cut by the image border gains nothing from the cut. The box's fill counts the
  pixels on the candidate's surface and ``hole_fill_weight`` of its invalid ones (dark hair).
- **The torso below allowed**: the ring has no bottom (``ring_side_below``), so neck,
  shoulders and chest below the head cost nothing.
- **Several hypotheses**: the ``n_hypotheses`` best local maxima of the filter (one per
  head-sized box) are each checked against a head template (hypotheses.py: a head-sized
  sphere fitted to the hypothesis's surface points, scored by its inlier fraction, as a
  registration's fitness; flat, concave, too large or too small surfaces rejected); the
  winner has the best filter score plus ``template_weight`` times its template score among
  those the template accepts. The returned box says which won and why
  (``HeadBox.log_line``, also logged at DEBUG level).
- **The centre** is a mean shift of the head box over the winner's surface pixels, holes
  between them counted (``_refine_centre``), so it does not depend on where in the head the
  winning pixel lay.

Box sums come from integral images: one of the valid pixels and one per depth threshold
(every ``slab_step_m``) of the valid pixels nearer than it, on an image subsampled by
``downsample``, so a candidate's depth-relative counts are a few look-ups whatever its box
size. Cost on 512 x 424 clinic frames: 3-5 ms median CPU a frame, p95 4-7 ms (one thread,
a shared 2-core machine under load, ``tests/bench/localise_clinic.py``; the band-based filter
took 1.5-1.7 ms); it runs while the tracker initialises and re-acquires, not on tracked
frames. Accuracy there: the head centre within 40 mm in all 400 seeded clinic frames of
seeds 0-199, nominal and harsh (worst 26 mm; tuned on 0-99, 100-199 held out but looked at
while choosing; the band-based filter: 90 and 77 of 200), and in all 400 of seeds 400-599,
never tuned on (worst 34 mm; 399 of 400 on the clinic's layout before 888aee5, 43 mm).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from .cloud import check_depth
from .hypotheses import TemplateFit, TemplateSettings, check_head_template

log = logging.getLogger("tmsbot.head_tracker.localise")


@dataclass(frozen=True)
class LocaliseSettings:
    """Detection filter parameters; lengths in metres.

    Attributes
    ----------
    d_min_m, d_max_m : float
        Depth band in which a head may be (candidates only: the ring sees every depth).
    head_width_m, head_height_m : float
        Expected head extent across and along the image's vertical axis.
    ring_factor : float
        Outer box size over inner box size for the penalty ring (sides and top).
    ring_side_below : float
        The ring's sides end this many box half-heights below the candidate (0: at its row;
        1: at the box's bottom, Meyer's ring); below them (the torso) nothing is penalised.
        A seated patient's shoulders lie below the box (its bottom is at the chin): with 0
        the chest, whose sides were then unseen, beat the head in 20-25 of 100 clinic frames
        (``tests/bench/localise_clinic.py --seeds 0:200 --set ring_side_below=0``).
    ring_weight : float
        Penalty of the ring's share that is not background (same surface or in front).
    behind_margin_m : float
        A pixel more than this behind the candidate is background; a head's own surface spans
        ~0.1 m from the face to the ears, a headrest touching the skull lies ~0.2 m behind
        the face.
    front_margin_m : float
        A pixel more than this in front of the candidate is not on its surface (not fill).
    unknown_weight : float
        Penalty of the ring's invalid share (0: ignored; ``ring_weight``: as a wall). Small:
        a head in front of nothing (out of range) is all invalid around.
    border_weight : float
        Penalty of the ring's share off the image.
    hole_fill_weight : float
        An invalid pixel in the box counts this much of a surface pixel in its fill.
    slab_step_m : float
        Depth thresholds of the integral images are this far apart (the margins are rounded to
        it).
    downsample : int
        The filter runs on every ``downsample``-th pixel and row (box sums stay exact there).
    n_hypotheses : int
        Local maxima of the filter checked against the head template.
    template_weight : float
        A hypothesis's total score is its filter score plus this times its template score.
    template_depth_m : float
        The template sees the hypothesis's points at most this far behind its surface's
        near end (a head's visible surface spans ~0.1 m in depth).
    template : TemplateSettings
        The head template check (hypotheses.py).
    centre_behind_surface_m : float
        Head centre lies this far behind the mean depth of the visible head surface
        (2/3 of the radius for a sphere; 0.075 m fits the simulated adult head seen
        frontally, whose nose and brows stand proud of the face).
    centre_below_m : float
        Head centre (ear axis) lies this far below the silhouette centroid, along the image's
        down axis: the skull is taller above the ears than the jaw is below them.
    refine_iterations, refine_box_below, refine_unknown_weight : int, float, float
        The centre's refinement (``_refine_centre``): mean-shift steps of the head box, how
        far below its centre the box reaches (in half-heights), the weight of its invalid
        pixels against surface ones.
    surface_behind_m, surface_front_m : float
        In the refinement, the head's surface is the pixels at most this far behind / in
        front of the hypothesis's depth (a headrest touching the skull lies farther back).
    refine_from_near_end : bool
        Measure ``surface_behind_m`` from the surface's near end (its 5th percentile) rather
        than the hypothesis's pixel: a pixel on the side of the head admitted the headrest
        (a harsh clinic frame, seed 116 of an earlier clinic layout, was 85 mm off; on today's
        seeds 0-199 it changes nothing).
    crop_factor : float
        Crop box size over the expected head size.
    min_score : float
        A best filter score below this means "no head".
    min_pixels : int
        Fewer head-surface pixels inside the head box than this means "no head".
    grid_stride : int
        Candidate centres are scored on this pixel grid of the subsampled image (2: every
        4th full-image pixel and row; 1 cost ~2 ms more a frame and found the same heads).
    """

    d_min_m: float = 0.4
    d_max_m: float = 1.6
    head_width_m: float = 0.16
    head_height_m: float = 0.22
    ring_factor: float = 2.0
    ring_side_below: float = 1.0
    ring_weight: float = 4.0
    behind_margin_m: float = 0.15
    front_margin_m: float = 0.1
    unknown_weight: float = 0.25
    hole_fill_weight: float = 0.5
    border_weight: float = 1.0
    slab_step_m: float = 0.025
    downsample: int = 2
    n_hypotheses: int = 6
    template_weight: float = 0.3
    template_depth_m: float = 0.12
    template: TemplateSettings = field(default_factory=TemplateSettings)
    centre_behind_surface_m: float = 0.075
    centre_below_m: float = 0.012
    refine_iterations: int = 5
    refine_box_below: float = 0.9
    refine_unknown_weight: float = 1.0
    surface_behind_m: float = 0.1
    surface_front_m: float = 0.13
    refine_from_near_end: bool = True
    crop_factor: float = 1.35
    min_score: float = 0.2
    min_pixels: int = 150
    grid_stride: int = 2

    def __post_init__(self) -> None:
        if not 0.0 < self.d_min_m < self.d_max_m:
            raise ValueError(f"need 0 < d_min_m < d_max_m, got {self.d_min_m}, {self.d_max_m}")
        if self.head_width_m <= 0 or self.head_height_m <= 0:
            raise ValueError("head_width_m and head_height_m must be > 0")
        if self.ring_factor <= 1.0 or self.crop_factor <= 0.0 or self.grid_stride < 1:
            raise ValueError("need ring_factor > 1, crop_factor > 0, grid_stride >= 1")
        if self.behind_margin_m <= 0 or self.front_margin_m <= 0 or self.slab_step_m <= 0:
            raise ValueError(
                "need behind_margin_m, front_margin_m and slab_step_m > 0, got "
                f"{self.behind_margin_m}, {self.front_margin_m}, {self.slab_step_m}"
            )
        if not 0.0 <= self.unknown_weight <= self.ring_weight or self.border_weight < 0:
            raise ValueError(
                "need 0 <= unknown_weight <= ring_weight and border_weight >= 0, got "
                f"{self.unknown_weight}, {self.ring_weight}, {self.border_weight}"
            )
        if not 0.0 <= self.hole_fill_weight <= 1.0 or not -1.0 <= self.ring_side_below <= 1.0:
            raise ValueError(
                "need hole_fill_weight in [0, 1] and ring_side_below in [-1, 1], got "
                f"{self.hole_fill_weight}, {self.ring_side_below}"
            )
        if self.downsample < 1 or self.n_hypotheses < 1 or self.template_weight < 0:
            raise ValueError("need downsample >= 1, n_hypotheses >= 1, template_weight >= 0")


@dataclass(frozen=True)
class Hypothesis:
    """One local maximum of the detection filter and its template check.

    Attributes
    ----------
    u, v : float
        Candidate pixel (full image).
    depth_m : float
        The candidate pixel's depth, metres.
    score : float
        Filter score: ``fill - penalty``.
    fill : float
        Share of the head box on the candidate's surface.
    penalty : float
        The ring's penalty: ``ring_weight`` x its share not background, plus
        ``unknown_weight`` x its invalid share and ``border_weight`` x its share off the image.
    template : TemplateFit
        The head template's fit to the hypothesis's surface points.
    total : float
        ``score + template_weight * template.score`` (-inf when the template rejects it).
    """

    u: float
    v: float
    depth_m: float
    score: float
    fill: float
    penalty: float
    template: TemplateFit
    total: float

    def describe(self) -> str:
        """``u,v,z fill-penalty=score template(r,fitness)=t total`` in one token."""
        t = self.template
        why = f"r={t.radius_m:.3f},fit={t.fitness:.2f}" + ("" if t.ok else f",{t.reason}")
        return (
            f"({self.u:.0f},{self.v:.0f},{self.depth_m:.2f}m "
            f"fill={self.fill:.2f}-ring={self.penalty:.2f}={self.score:.2f} "
            f"template[{why}]={t.score:.2f} total={self.total:.2f})"
        ).replace(" ", ";")


@dataclass(frozen=True)
class HeadBox:
    """A detected head.

    Attributes
    ----------
    u, v : float
        Pixel of the head centre (sub-pixel).
    depth_m : float
        Estimated depth of the head centre (behind the visible surface), metres.
    u0, v0, u1, v1 : int
        Half-open crop box, larger than the head, clipped to the image.
    score : float
        The winning hypothesis's filter score (``Hypothesis.score``); higher is more
        head-like, at most ~1.
    surface_depth_m : float
        Mean depth of the head-surface pixels inside the head box, metres.
    hypotheses : tuple of Hypothesis
        Every hypothesis checked, best filter score first.
    winner : int
        Index of the winning one in ``hypotheses`` (-1 when not known).
    """

    u: float
    v: float
    depth_m: float
    u0: int
    v0: int
    u1: int
    v1: int
    score: float
    surface_depth_m: float
    hypotheses: tuple[Hypothesis, ...] = ()
    winner: int = -1

    @property
    def roi(self) -> tuple[int, int, int, int]:
        """The crop box as ``(u0, v0, u1, v1)``."""
        return self.u0, self.v0, self.u1, self.v1

    def centre_cam(self, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
        """Head centre in the camera frame, (3,) float64 metres."""
        z = self.depth_m
        return np.array([(self.u - cx) / fx * z, (self.v - cy) / fy * z, z])

    def log_line(self) -> str:
        """One ``key=value`` line: the head, which hypothesis won and every one's scores."""
        return (
            f"event=head_localised u={self.u:.1f} v={self.v:.1f} depth_m={self.depth_m:.3f} "
            f"winner={self.winner} n_hypotheses={len(self.hypotheses)} "
            + " ".join(f"h{i}={h.describe()}" for i, h in enumerate(self.hypotheses))
        )


class _Boxes:
    """Half-open boxes (n of them) as flat offsets of their corners into integral images of
    width ``w1``, for sums gathered with ``np.take`` (faster than 2-D fancy indexing)."""

    def __init__(self, w1: int, u0, v0, u1, v1):
        self.c = (v1 * w1 + u1, v0 * w1 + u1, v1 * w1 + u0, v0 * w1 + u0)

    def sum(self, flat: np.ndarray, offset=0) -> np.ndarray:
        """Box sums from ``flat`` (raveled integral images); ``offset`` (n,) picks the image."""
        a, b, c, d = (np.take(flat, x + offset) for x in self.c)
        return a - b - c + d


@dataclass(frozen=True)
class _Filter:
    """The detection filter over the candidates (all arrays (n,), subsampled pixels)."""

    us: np.ndarray
    vs: np.ndarray
    z_m: np.ndarray
    score: np.ndarray
    fill: np.ndarray
    penalty: np.ndarray
    n_same: np.ndarray


def _detection_filter(depth_mm: np.ndarray, fx: float, fy: float, s: LocaliseSettings):
    """Score every in-band pixel of the (subsampled) image ``depth_mm`` (see the module)."""
    import cv2

    height, width = depth_mm.shape
    valid = depth_mm > 0
    inband = (depth_mm >= int(s.d_min_m * 1000)) & (depth_mm <= int(s.d_max_m * 1000))
    g = s.grid_stride
    grid = np.zeros_like(inband)
    grid[::g, ::g] = inband[::g, ::g]
    vs, us = np.nonzero(grid)
    if vs.size == 0:
        return None
    z_mm = depth_mm[vs, us].astype(np.float32)

    # Integral images of "valid and nearer than t_k" for thresholds spanning every candidate's
    # front and behind limits.
    step_mm = s.slab_step_m * 1000.0
    t0_mm = np.floor((float(z_mm.min()) - s.front_margin_m * 1000.0) / step_mm) * step_mm
    t1_mm = float(z_mm.max()) + s.behind_margin_m * 1000.0
    n_slabs = int(np.ceil((t1_mm - t0_mm) / step_mm)) + 1
    d_far = np.where(valid, depth_mm, np.uint16(65535))
    stack = np.empty((n_slabs, height + 1, width + 1), np.int32)
    for k in range(n_slabs):
        stack[k] = cv2.integral((d_far <= t0_mm + k * step_mm).view(np.uint8), sdepth=cv2.CV_32S)
    ii_valid = cv2.integral(valid.view(np.uint8), sdepth=cv2.CV_32S)

    def slab(limit_mm):
        return np.clip(np.rint((limit_mm - t0_mm) / step_mm), 0, n_slabs - 1).astype(np.intp)

    k_lo = slab(z_mm - s.front_margin_m * 1000.0)  # nearer than this: in front
    k_hi = slab(z_mm + s.behind_margin_m * 1000.0)  # farther than this: behind

    z = z_mm * 1e-3
    hw = (0.5 * s.head_width_m * fx) / z
    hh = (0.5 * s.head_height_m * fy) / z

    def cu(a):
        return np.clip(np.rint(a).astype(np.int32), 0, width)

    def cv(a):
        return np.clip(np.rint(a).astype(np.int32), 0, height)

    # Inner (head) box; the outer box spans the ring's sides and top, down to the ring's
    # bottom; "mid" is the inner box's part of the outer box (what is not ring).
    iu0, iu1 = cu(us - hw), cu(us + hw + 1)
    iv0, iv1 = cv(vs - hh), cv(vs + hh + 1)
    k = s.ring_factor
    b = s.ring_side_below
    ou0, ou1 = cu(us - k * hw), cu(us + k * hw + 1)
    ov0, ov1 = cv(vs - k * hh), cv(vs + b * hh + 1)

    w1 = width + 1
    plane = (height + 1) * w1
    flat = stack.ravel()
    off_lo = k_lo * plane
    off_hi = k_hi * plane
    inner = _Boxes(w1, iu0, iv0, iu1, iv1)
    n_same = (inner.sum(flat, off_hi) - inner.sum(flat, off_lo)).astype(np.float32)
    iv = ii_valid.ravel()
    n_invalid = ((iu1 - iu0) * (iv1 - iv0) - inner.sum(iv)).astype(np.float32)
    # Fill over the nominal box area: a box cut by the image border scores lower.
    a_in = (2 * hw + 1) * (2 * hh + 1)
    fill = (n_same + s.hole_fill_weight * n_invalid) / a_in

    outer = _Boxes(w1, ou0, ov0, ou1, ov1)
    mid = _Boxes(w1, iu0, iv0, iu1, np.maximum(iv0, np.minimum(ov1, iv1)))
    nearer_hi = outer.sum(flat, off_hi) - mid.sum(flat, off_hi)
    nearer_lo = outer.sum(flat, off_lo) - mid.sum(flat, off_lo)
    same_r = (nearer_hi - nearer_lo).astype(np.float32)
    behind_r = (outer.sum(iv) - mid.sum(iv) - nearer_hi).astype(np.float32)
    # The ring's nominal area (off-image part included): what is neither same surface nor
    # background there is unknown (invalid, off the image, in front).
    a_ring = (2 * k * hw + 1) * ((k + b) * hh + 1) - (2 * hw + 1) * ((1 + b) * hh + 1)
    front_r = nearer_lo.astype(np.float32)
    in_image = (ou1 - ou0) * (ov1 - ov0) - (iu1 - iu0) * np.maximum(np.minimum(ov1, iv1) - iv0, 0)
    off_image = np.clip(a_ring - in_image, 0.0, None)
    invalid_r = np.clip(in_image - same_r - behind_r - front_r, 0.0, None)
    penalty = (
        s.ring_weight * (same_r + front_r)
        + s.unknown_weight * invalid_r
        + s.border_weight * off_image
    ) / a_ring
    return _Filter(us, vs, z, fill - penalty, fill, penalty, n_same)


def _local_maxima(f: _Filter, s: LocaliseSettings, fx: float, fy: float) -> list[int]:
    """Indices of the ``n_hypotheses`` best candidates, none inside a better one's head box
    (greedy non-maximum suppression: one hypothesis per head-sized object)."""
    # Candidates under min_score cannot win: only the others are ordered.
    good = np.flatnonzero(f.score >= s.min_score)
    order = good[np.argsort(-f.score[good])]
    us, vs = f.us[order].astype(np.float32), f.vs[order].astype(np.float32)
    inv_hw = f.z_m[order] / (0.5 * s.head_width_m * fx)
    inv_hh = f.z_m[order] / (0.5 * s.head_height_m * fy)
    alive = np.ones(order.size, dtype=bool)
    picked: list[int] = []
    while len(picked) < s.n_hypotheses:
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        i = idx[0]
        picked.append(int(order[i]))
        alive &= ((us - us[i]) * inv_hw[i]) ** 2 + ((vs - vs[i]) * inv_hh[i]) ** 2 > 1.0
    return picked


def _surface_points(depth_mm, u, v, z_m, fx, fy, cx, cy, s: LocaliseSettings):
    """Camera-frame points (n, 3) of the head box at pixel (u, v), depth ``z_m``, that lie on
    the candidate's surface: within the filter's margins, and at most ``template_depth_m``
    behind the surface's near end (its 5th percentile), so a headrest touching the back of
    the skull, which the margins admit, does not bend the fit; at most ~2x the template's cap.
    """
    height, width = depth_mm.shape
    hw = 0.5 * s.head_width_m * fx / z_m
    hh = 0.5 * s.head_height_m * fy / z_m
    u0, u1 = int(max(0, round(u - hw))), int(min(width, round(u + hw) + 1))
    v0, v1 = int(max(0, round(v - hh))), int(min(height, round(v + hh) + 1))
    area = max(1, (u1 - u0) * (v1 - v0))
    st = max(1, int(np.ceil(np.sqrt(area / (2 * s.template.max_points)))))
    patch = depth_mm[v0:v1:st, u0:u1:st].astype(np.float32) * 1e-3
    lo, hi = z_m - s.front_margin_m, z_m + s.behind_margin_m
    pv, pu = np.nonzero((patch >= lo) & (patch <= hi))
    zz = patch[pv, pu]
    if zz.size:
        keep = zz <= np.percentile(zz, 5) + s.template_depth_m
        pv, pu, zz = pv[keep], pu[keep], zz[keep]
    uu = pu * st + u0
    vv = pv * st + v0
    return np.stack([(uu - cx) / fx * zz, (vv - cy) / fy * zz, zz], axis=1)


def _refine_centre(depth_mm, u, v, z_m, fx, fy, s: LocaliseSettings):
    """``(u, v, surface depth m)`` of the head around hypothesis pixel (u, v), depth ``z_m``:
    the centroid of a head box's pixels on the hypothesis's surface, the box moved onto it
    ``refine_iterations`` times (a mean shift, so where in the head the hypothesis lay does not
    matter), or None with fewer than ``min_pixels`` surface pixels.

    The box reaches ``refine_box_below`` half-heights below its centre (not the whole half
    height: the neck and shoulders would pull it down), and its invalid pixels that lie
    between surface pixels of their row count ``refine_unknown_weight`` of a surface pixel:
    dark hair, which the sensor misses, is still head, while the invalid pixels around a head
    in front of nothing are not. Without them (``refine_unknown_weight=0``) the harsh
    profile's hair holes left the centre lower: 183 of 200 clinic frames within 40 mm instead
    of 200, median error 16.2-16.5 instead of 10.4-10.6 mm (``tests/bench/localise_clinic.py
    --seeds 0:200 --set refine_unknown_weight=0``).
    """
    height, width = depth_mm.shape
    hw = 0.5 * s.head_width_m * fx / z_m
    hh = 0.5 * s.head_height_m * fy / z_m
    surface = z_m
    for _ in range(s.refine_iterations):
        u0, u1 = int(max(0, round(u - hw))), int(min(width, round(u + hw) + 1))
        v0 = int(max(0, round(v - hh)))
        v1 = int(min(height, round(v + s.refine_box_below * hh) + 1))
        if u1 <= u0 or v1 <= v0:
            return None
        patch = depth_mm[v0:v1, u0:u1].astype(np.float32) * 1e-3
        d = patch - z_m
        near = (patch > 0) & (d < s.surface_behind_m) & (d > -s.surface_front_m)
        if near.sum() < s.min_pixels:
            return None
        if s.refine_from_near_end:
            # The head's surface reaches surface_behind_m behind its near end, wherever in the
            # head the hypothesis's pixel lay (a pixel on the ear admits the headrest).
            z_near = float(np.percentile(patch[near], 5))
            near &= patch < z_near + s.surface_behind_m
        # Invalid pixels between surface pixels of their row are holes in the head (dark
        # hair); outside them they are whatever lies around it.
        run = np.cumsum(near, axis=1)
        inside = (run > 0) & (run < run[:, -1:])
        w = near + s.refine_unknown_weight * ((patch == 0) & inside)
        total = float(w.sum())
        u = float(w.sum(axis=0) @ np.arange(u0, u1)) / total
        v = float(w.sum(axis=1) @ np.arange(v0, v1)) / total
        surface = float(patch[near].mean())
    return u, v, surface


def localise_head(
    depth_mm: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    settings: LocaliseSettings | None = None,
) -> HeadBox | None:
    """Locate the head centre and a crop box around it.

    Parameters
    ----------
    depth_mm : (H, W) uint16
        Depth image in millimetres, 0 = invalid.
    fx, fy, cx, cy : float
        Pinhole intrinsics in pixels.
    settings : LocaliseSettings, optional
        Filter parameters; defaults when None.

    Returns
    -------
    HeadBox or None
        None for an empty or all-invalid image, or when no hypothesis scores above
        ``settings.min_score`` and passes the head template. The box's ``hypotheses`` and
        ``log_line()`` say which hypothesis won and why (also logged at DEBUG level).

    Raises
    ------
    ValueError
        When ``depth_mm`` is not a 2-D uint16 array.
    """
    s = settings or LocaliseSettings()
    check_depth(depth_mm)
    height, width = depth_mm.shape
    f = s.downsample
    sub = depth_mm[::f, ::f]
    filt = _detection_filter(sub, fx / f, fy / f, s)
    if filt is None:
        return None
    hyps: list[Hypothesis] = []
    for i in _local_maxima(filt, s, fx / f, fy / f):
        u, v, z = float(filt.us[i] * f), float(filt.vs[i] * f), float(filt.z_m[i])
        score = float(filt.score[i])
        if filt.n_same[i] * f * f < s.min_pixels:
            tpl = TemplateFit(np.full(3, np.nan), np.inf, np.nan, 0.0, 0, 0.0, "few pixels")
        else:
            pts = _surface_points(depth_mm, u, v, z, fx, fy, cx, cy, s)
            tpl = check_head_template(pts, s.template)
        total = score + s.template_weight * tpl.score if tpl.ok else -np.inf
        hyps.append(
            Hypothesis(u, v, z, score, float(filt.fill[i]), float(filt.penalty[i]), tpl, total)
        )
    if not hyps:
        log.debug("event=no_head best_filter_score=%.2f", float(filt.score.max()))
        return None
    best = int(np.argmax([h.total for h in hyps]))
    if not np.isfinite(hyps[best].total):
        log.debug("event=no_head %s", " ".join(f"h{i}={h.describe()}" for i, h in enumerate(hyps)))
        return None
    h = hyps[best]

    refined = _refine_centre(depth_mm, h.u, h.v, h.depth_m, fx, fy, s)
    if refined is None:
        return None
    u_c, v_c, surface = refined
    v_c += s.centre_below_m * fy / surface
    depth_c = surface + s.centre_behind_surface_m
    cw = s.crop_factor * 0.5 * s.head_width_m * fx / surface
    ch = s.crop_factor * 0.5 * s.head_height_m * fy / surface
    box = HeadBox(
        u=u_c,
        v=v_c,
        depth_m=depth_c,
        u0=int(max(0, np.floor(u_c - cw))),
        v0=int(max(0, np.floor(v_c - ch))),
        u1=int(min(width, np.ceil(u_c + cw) + 1)),
        v1=int(min(height, np.ceil(v_c + ch) + 1)),
        score=h.score,
        surface_depth_m=surface,
        hypotheses=tuple(hyps),
        winner=best,
    )
    if log.isEnabledFor(logging.DEBUG):
        log.debug("%s", box.log_line())
    return box
