"""Watch the still room for a camera that moved: the static scene registered to its reference.

The room, the chair and the headrest do not move; the head and the body do. A knock on the
camera or a loose clamp therefore shows as the whole static scene moving in the image, while a
head tracker alone would report it as head motion (and a coil would follow it). The still
frames that build the head's reference also give an averaged depth image of the whole view;
its pixels away from the head and from the torso below it (which breathes and drifts) are the
static scene. Every ``check_every`` frames the live frame's static pixels are registered to it
(projective point-to-plane Gauss-Newton, as the head registrar's, on a ``stride_px``-subsampled
grid: the camera's own motion ``T_cam_cam0``, the reference camera in the live one). Only the
directions the static scene pins are estimated: a plain wall behind the patient fixes the
depth and two tilts, not a slide along itself, and an unconstrained direction wandered with the
noise (a still camera in front of a wall, a headrest and a torso was flagged moved on 178 of
180 frames, tests/bench/seated_head.py --seed 2); a direction whose white-noise standard
deviation at the head exceeds ``max_direction_sigma_m`` or ``max_direction_sigma_deg`` is
held (a knock along it goes unseen: there is nothing to see it by). When that motion
shifts the head's reference centre by more than ``max_head_shift_m`` (the apparent head motion
it causes, what a coil would follow) or turns by more than ``max_rotation_deg``, on
``confirm_checks`` checks in a row, the camera has moved; it is back once as many checks in a
row find it within half of both. The shift is judged at the head, not at the camera's origin:
the static scene lies 1.4-2.7 m away, and a rotation error of its fit of 0.02 deg moves the
origin by 0.7 mm, the head between them less (still camera, nominal noise, sim.clinic layout
1: up to 0.97 mm at the origin, 0.6 mm at the head).

Pure numpy (the registrar's); no clock, no bus.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import invert, rotation_angle_rad

from .register import se3_exp


@dataclass(frozen=True)
class CameraMotionSettings:
    """Camera-motion watch parameters (lengths metres).

    Attributes
    ----------
    enabled : bool
        False: no watch (``camera_moved`` always False).
    stride_px : int
        Pixel stride of the static grid (4: ~13k pixels of a 512 x 424 frame).
    head_margin_m : float
        Pixels within the head reference's radius plus this of the head centre (at reference
        time, and of its last tracked pose live) are not static.
    body_below_m, body_half_width_m, body_depth_m : float
        The torso's zone, not static either: more than ``body_below_m`` below the head centre,
        within ``body_half_width_m`` of it sideways and ``body_depth_m`` in depth.
    check_every : int
        Frames between checks.
    max_head_shift_m, max_rotation_deg : float
        A camera displacement past either is a move (a 2 mm / 0.2 deg bump is to be seen):
        the head centre's apparent shift, and the rotation angle. A still camera's estimate
        wanders with the sensor's slowly varying correlated depth field: at most 0.67-0.76 mm
        / 0.045 deg (nominal), 0.95-1.0 mm / 0.06-0.1 deg (harsh) over 2 s in sim.clinic
        layouts 1-3; a 2 mm / 0.2 deg knock shifts the head 5.1-5.7 mm.
    confirm_checks : int
        Checks in a row that must agree before the state changes.
    max_points : int
        A check registers at most this many static points (an even subsample).
    max_iterations : int
        ICP iterations a check (warm-started from the last estimate).
    min_points : int
        Fewer static live points than this: no verdict (the state stays).
    min_fitness : float
        A check whose registration pairs fewer of its points within ``max_corr_m`` gives no
        verdict.
    max_corr_m, tukey_k_m : float
        Pairs farther than this along the normal are ignored; Tukey scale of the rest.
    max_direction_sigma_m, max_direction_sigma_deg : float
        A motion direction (an eigenvector of the normal equations) is estimated only when its
        standard deviation, moving the head centre, is below the first and, turning, below
        the second.
    instant_factor : float
        A displacement past this many times either threshold is a move at once, without
        ``confirm_checks``: a knock shows the head 5 mm away at once, and confirming it over
        three checks (6 frames) let the coil follow the apparent motion for 0.2 s.
    quick_points, quick_iterations : int
        :meth:`CameraMotionMonitor.quick_check`, run on every frame before the pose goes out,
        registers at most this many static points with this many iterations, and only judges
        the instant threshold (0 points: no quick check).
    """

    enabled: bool = True
    stride_px: int = 4
    head_margin_m: float = 0.1
    body_below_m: float = 0.05
    body_half_width_m: float = 0.35
    body_depth_m: float = 0.45
    check_every: int = 2
    max_head_shift_m: float = 0.0015
    max_rotation_deg: float = 0.15
    confirm_checks: int = 3
    max_points: int = 3000
    max_iterations: int = 6
    min_points: int = 300
    min_fitness: float = 0.5
    max_corr_m: float = 0.03
    tukey_k_m: float = 0.01
    max_direction_sigma_m: float = 0.0003
    max_direction_sigma_deg: float = 0.03
    instant_factor: float = 2.0
    quick_points: int = 600
    quick_iterations: int = 2

    def __post_init__(self) -> None:
        if self.stride_px < 1 or self.check_every < 1 or self.confirm_checks < 1:
            raise ValueError(
                "stride_px, check_every and confirm_checks must be >= 1, got "
                f"{self.stride_px}, {self.check_every}, {self.confirm_checks}"
            )
        if self.instant_factor < 1.0 or self.quick_points < 0 or self.quick_iterations < 1:
            raise ValueError(
                "instant_factor must be >= 1, quick_points >= 0, quick_iterations >= 1, got "
                f"{self.instant_factor}, {self.quick_points}, {self.quick_iterations}"
            )
        if self.max_head_shift_m <= 0 or self.max_rotation_deg <= 0:
            raise ValueError(
                "max_head_shift_m and max_rotation_deg must be > 0, got "
                f"{self.max_head_shift_m}, {self.max_rotation_deg}"
            )


def _grid_normals(P: np.ndarray, valid: np.ndarray, max_step_m: float) -> np.ndarray:
    """Unit normals (h, w, 3) of an organised cloud ``P`` (h, w, 3) by central differences,
    oriented towards the camera; zero where a neighbour is missing or steps more than
    ``max_step_m`` (a depth edge)."""
    n = np.zeros_like(P)
    tu = P[1:-1, 2:] - P[1:-1, :-2]
    tv = P[2:, 1:-1] - P[:-2, 1:-1]
    ok = valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1]
    ok &= (np.abs(tu[..., 2]) < max_step_m) & (np.abs(tv[..., 2]) < max_step_m)
    cr = np.cross(tv, tu)
    norm = np.linalg.norm(cr, axis=-1)
    ok &= norm > 1e-12
    inner = np.where(ok[..., None], cr / np.maximum(norm, 1e-12)[..., None], 0.0)
    flip = np.einsum("...i,...i->...", inner, P[1:-1, 1:-1]) > 0
    inner[flip] *= -1.0
    n[1:-1, 1:-1] = inner
    return n


class CameraMotionMonitor:
    """Accumulates the static scene with the head's reference frames, then checks frames.

    Parameters
    ----------
    intrinsics : (fx, fy, cx, cy)
        Pixels, of the full image.
    settings : CameraMotionSettings, optional
    """

    def __init__(self, intrinsics, settings: CameraMotionSettings | None = None) -> None:
        self.s = settings or CameraMotionSettings()
        self.k = tuple(float(x) for x in intrinsics)
        self.reset()

    def reset(self) -> None:
        """Forget the accumulated frames and the static model."""
        self._sum: np.ndarray | None = None
        self._count: np.ndarray | None = None
        self.n = 0
        self._z: np.ndarray | None = None  # static depth (h, w) m on the strided grid, 0 none
        self._n: np.ndarray | None = None  # its normals (h, w, 3)
        self._static: np.ndarray | None = None  # (h, w) bool on the strided grid
        self._rays: np.ndarray | None = None  # (h, w, 2) ray slopes of the strided grid
        self.T_cam_cam0 = np.eye(4)
        self._centre = np.zeros(3)  # the head's reference centre, camera frame
        #: The last check's apparent shift of the head centre (m) and rotation (deg).
        self.head_shift_m = 0.0
        self.rotation_deg = 0.0
        #: Motion directions the last check could estimate (0-6; see max_direction_sigma_m).
        self.observable_directions = 0
        self.moved = False
        self._streak = 0
        self._frames = 0

    @property
    def ready(self) -> bool:
        """True once the static model is built."""
        return self._z is not None

    def add_reference_frame(self, depth_mm: np.ndarray) -> None:
        """Accumulate one of the still frames the head reference averages (the first of a new
        accumulation restarts this one: call :meth:`reset` first)."""
        s = self.s.stride_px
        d = depth_mm[::s, ::s].astype(np.float64)
        if self._sum is None:
            self._sum = np.zeros_like(d)
            self._count = np.zeros(d.shape, dtype=np.int32)
        valid = d > 0
        self._sum[valid] += d[valid]
        self._count[valid] += 1
        self.n += 1

    def build(self, centre_cam: np.ndarray, head_radius_m: float, min_valid_fraction=0.75):
        """Build the static model from the accumulated frames, the head at ``centre_cam`` (3,)
        of radius ``head_radius_m`` (m) left out, and the torso's zone below it.

        Returns the number of static pixels (0: no model, the watch stays off)."""
        if self.n == 0 or self._sum is None:
            return 0
        fx, fy, cx, cy = self.k
        s = self.s.stride_px
        h, w = self._sum.shape
        keep = self._count >= max(1, int(np.ceil(min_valid_fraction * self.n)))
        z = np.where(keep, self._sum / np.maximum(self._count, 1), 0.0) * 1e-3
        rx = ((np.arange(w) * s - cx) / fx)[None, :].repeat(h, axis=0)
        ry = ((np.arange(h) * s - cy) / fy)[:, None].repeat(w, axis=1)
        P = np.stack([rx * z, ry * z, z], axis=-1)
        rel = P - np.asarray(centre_cam, float)
        near_head = np.linalg.norm(rel, axis=-1) < head_radius_m + self.s.head_margin_m
        body = (
            (rel[..., 1] > self.s.body_below_m)
            & (np.abs(rel[..., 0]) < self.s.body_half_width_m)
            & (np.abs(rel[..., 2]) < self.s.body_depth_m)
        )
        static = keep & ~near_head & ~body
        # Normals on the whole averaged image (edges of the static zone keep theirs).
        normals = _grid_normals(P, keep, max_step_m=0.02 * s)
        static &= np.linalg.norm(normals, axis=-1) > 0.5
        n_static = int(static.sum())
        if n_static < self.s.min_points:
            return 0
        self._z = np.where(static, z, 0.0)
        self._n = np.where(static[..., None], normals, 0.0)
        self._centre = np.asarray(centre_cam, float).copy()
        self._static = static
        self._static_idx = np.flatnonzero(static)
        self._rays = np.stack([rx, ry], axis=-1).astype(np.float32)
        self._sum = self._count = None  # the sums are no longer needed
        return n_static

    def _fit(
        self, p: np.ndarray, max_iterations: int | None = None, sigma_scale: float = 1.0
    ) -> np.ndarray | None:
        """``T_cam_cam0`` (4, 4) registering live static points ``p`` (n, 3, m) to the static
        model in its observable directions (``max_direction_sigma_*`` times ``sigma_scale``),
        from the last estimate; None without a verdict."""
        s = self.s
        iterations = s.max_iterations if max_iterations is None else max_iterations
        fx, fy, cx, cy = self.k
        st = s.stride_px
        fx, fy, cx, cy = fx / st, fy / st, cx / st, cy / st
        h, w = self._z.shape
        T = invert(self.T_cam_cam0)  # T_cam0_cam: live points into the reference camera
        R, t = T[:3, :3], T[:3, 3]
        c = self._centre
        max_sigma_rad = np.radians(s.max_direction_sigma_deg) * sigma_scale
        max_sigma_m = s.max_direction_sigma_m * sigma_scale
        fitness = 0.0
        for _ in range(iterations):
            q = p @ R.T + t
            qz = np.maximum(q[:, 2], 1e-3)
            u, v = fx * q[:, 0] / qz + cx, fy * q[:, 1] / qz + cy
            iu, iv = np.floor(u).astype(np.intp), np.floor(v).astype(np.intp)
            ok = (q[:, 2] > 1e-3) & (iu >= 0) & (iv >= 0) & (iu < w - 1) & (iv < h - 1)
            iu, iv, au, av, qi = iu[ok], iv[ok], (u - iu)[ok], (v - iv)[ok], q[ok]
            z00, z01 = self._z[iv, iu], self._z[iv, iu + 1]
            z10, z11 = self._z[iv + 1, iu], self._z[iv + 1, iu + 1]
            full = (z00 > 0) & (z01 > 0) & (z10 > 0) & (z11 > 0)
            zr = (z00 + au * (z01 - z00)) * (1 - av) + (z10 + au * (z11 - z10)) * av
            n = self._n[iv + (av > 0.5), iu + (au > 0.5)]
            # The surface point on q's own ray (projective association, as register.py).
            d = qi * (1.0 - zr / qi[:, 2])[:, None]
            e = np.einsum("ij,ij->i", d, n)
            sel = full & (np.abs(e) < s.max_corr_m)
            fitness = float(np.count_nonzero(sel)) / max(1, p.shape[0])
            if fitness < s.min_fitness:
                return None
            qi, n, e = qi[sel], n[sel], e[sel]
            wgt = np.clip(1.0 - (e / s.tukey_k_m) ** 2, 0.0, None) ** 2
            J = np.concatenate([np.cross(qi, n), n], axis=1)
            Jw = J * wgt[:, None]
            H, g = Jw.T @ J, Jw.T @ e
            sigma2 = float(wgt @ (e * e)) / max(float(wgt.sum()), 1e-12)
            lam, V = np.linalg.eigh(H)
            lam = np.maximum(lam, 1e-30)
            sd = np.sqrt(sigma2 / lam)  # white-noise std along each eigenvector
            shift = np.linalg.norm(np.cross(V[:3].T, c) + V[3:].T, axis=1)
            turn = np.linalg.norm(V[:3].T, axis=1)
            obs = (sd * shift < max_sigma_m) & (sd * turn < max_sigma_rad)
            xi = -V[:, obs] @ ((V[:, obs].T @ g) / lam[obs])
            dT = se3_exp(xi)
            R = dT[:3, :3] @ R
            t = dT[:3, :3] @ t + dT[:3, 3]
            if np.linalg.norm(np.cross(xi[:3], c) + xi[3:]) < 2e-5:
                break
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        self.observable_directions = int(np.count_nonzero(obs))
        return invert(T)

    def check(
        self,
        depth_mm: np.ndarray,
        head_centre_cam: np.ndarray | None,
        head_radius_m: float,
        exclude: tuple = (),
    ) -> bool:
        """Register this frame's static pixels to the model (every ``check_every`` calls);
        returns whether the camera counts as moved now.

        Parameters
        ----------
        depth_mm : (H, W) uint16
        head_centre_cam : (3,) or None
            The head's centre now (its points are left out), None when unknown.
        head_radius_m : float
        exclude : tuple
            Objects with ``inside(points) -> bool`` (the tracker's exclusions: coil, arm).
        """
        if self._z is None:
            return False
        self._frames += 1
        if (self._frames - 1) % self.s.check_every:
            return self.moved
        p = self._static_points(
            depth_mm, head_centre_cam, head_radius_m, exclude, self.s.max_points
        )
        if p is None:
            return self.moved
        fit = self._fit(p)
        if fit is None:
            return self.moved
        T = self.T_cam_cam0 = fit
        t, a = self.head_shift_m, self.rotation_deg = self._displacement(T)
        s = self.s
        if not self.moved and self._instant(t, a):
            self.moved, self._streak = True, 0
            return True
        if not self.moved:
            out = t > s.max_head_shift_m or a > s.max_rotation_deg
        else:  # back: within half of both thresholds
            out = not (t < 0.5 * s.max_head_shift_m and a < 0.5 * s.max_rotation_deg)
        self._streak = self._streak + 1 if out != self.moved else 0
        if self._streak >= s.confirm_checks:
            self.moved, self._streak = out, 0
        return self.moved

    def quick_check(
        self,
        depth_mm: np.ndarray,
        head_centre_cam: np.ndarray | None,
        head_radius_m: float,
        exclude: tuple = (),
    ) -> bool:
        """A cheap check for the frame whose pose is about to go out (the tracker runs it
        before registering): at most ``quick_points`` static points, ``quick_iterations``
        iterations from the last estimate; only a displacement past ``instant_factor`` times a
        threshold counts (a move at once, the estimate kept), anything less leaves the state
        and the estimate to :meth:`check`. Arguments as :meth:`check`; returns ``moved``."""
        s = self.s
        if self._z is None or self.moved or s.quick_points <= 0:
            return self.moved
        p = self._static_points(depth_mm, head_centre_cam, head_radius_m, exclude, s.quick_points)
        # The directions a full check (max_points) would estimate: fewer points, a larger
        # white-noise spread of each.
        scale = float(np.sqrt(s.max_points / s.quick_points))
        fit = None if p is None else self._fit(p, s.quick_iterations, max(1.0, scale))
        if fit is not None:
            t, a = self._displacement(fit)
            if self._instant(t, a):
                self.T_cam_cam0, self.head_shift_m, self.rotation_deg = fit, t, a
                self.moved, self._streak = True, 0
        return self.moved

    def _static_points(self, depth_mm, head_centre_cam, head_radius_m, exclude, max_points):
        """The frame's live static points (n, 3) float64 m, an even subsample of at most
        ``max_points``; None when fewer than ``min_points``."""
        st = self.s.stride_px
        idx = self._static_idx
        if len(idx) > 2 * max_points:  # read only an even share of the static pixels
            idx = idx[:: len(idx) // (2 * max_points)]
        d = depth_mm[::st, ::st].ravel()[idx]
        use = d > 0
        z = d[use].astype(np.float32) * np.float32(1e-3)
        r = self._rays.reshape(-1, 2)[idx[use]]
        p = np.stack([r[:, 0] * z, r[:, 1] * z, z], axis=1)
        keep = np.ones(len(p), dtype=bool)
        if head_centre_cam is not None:
            q = p - np.asarray(head_centre_cam, np.float32)
            lim = head_radius_m + self.s.head_margin_m
            keep &= np.einsum("ij,ij->i", q, q) > lim * lim
        for box in exclude:
            keep &= ~box.inside(p)
        p = p[keep]
        if p.shape[0] > max_points:
            p = p[:: -(-p.shape[0] // max_points)]  # ceil: an even subsample
        if p.shape[0] < min(self.s.min_points, max_points):
            return None
        return p.astype(np.float64)

    def _displacement(self, T_cam_cam0: np.ndarray) -> tuple[float, float]:
        """The head centre's apparent shift (m) and the turn (deg) of ``T_cam_cam0``."""
        c, T = self._centre, T_cam_cam0
        shift_m = float(np.linalg.norm(T[:3, :3] @ c + T[:3, 3] - c))
        return shift_m, float(np.degrees(rotation_angle_rad(T[:3, :3])))

    def _instant(self, shift_m: float, turn_deg: float) -> bool:
        f, s = self.s.instant_factor, self.s
        return shift_m > f * s.max_head_shift_m or turn_deg > f * s.max_rotation_deg
