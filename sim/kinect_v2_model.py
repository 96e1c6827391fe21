"""The Kinect v2 model applied frame by frame: a ``SensorProfile`` of ``sim.kinect_noise`` turned
into measured depth and IR from ray-cast truth (lateral jitter, flying pixels, axial noise with
its correlated and spatially filtered shares, hair holes, dropouts, range, quantisation).

All lengths in metres unless a name says otherwise; depth images are (H, W).
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtri

from tmsbot.sim.kinect_fields import SmoothField
from tmsbot.sim.kinect_noise import SensorProfile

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
        self._depth_field = SmoothField(rng, profile.field_length_px, profile.field_time_constant_s)
        # Hair holes come in clumps of a few pixels that change over about half a second.
        self._hair_field = SmoothField(rng, 4.0, 0.5, k=64)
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
