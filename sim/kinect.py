"""Kinect-v2-like depth and IR rendering of rigid meshes and a checkerboard by ray casting.

Camera convention is OpenCV's: x right, y down, z forward; pixel (u, v) has its centre at
integer coordinates, so the ray through it is ``((u - cx) / fx, (v - cy) / fy, 1)``. Depth is
the z coordinate of the hit (not the ray length), as a Kinect reports it.

Rendering: each mesh lives in its own static open3d ``RaycastingScene`` in its own object frame.
Per frame and per object, only the pixels inside the image rectangle bounding the projection of
the object's bounding sphere are cast, with the rays transformed into the object frame; the
nearest hit over objects wins. Moving a rigid object therefore costs nothing (no BVH rebuild),
and a head 1 m away costs ~7k rays instead of 217k. The checkerboard plate is intersected
analytically and its IR albedo super-sampled, so corner detection sees anti-aliased edges. The
objects are kept by ``sim.kinect_scene``, the rays cast at them by ``sim.kinect_cast``.

Errors: ``DepthRenderer(K, KinectNoise(), seed=...)`` keeps the first, simple model (i.i.d.
Gaussian depth noise growing with depth, dropouts, an incidence and edge filter);
``DepthRenderer(K, "nominal", seed=...)`` or ``DepthRenderer(K, sensor_profile("harsh"))``
uses the Kinect v2 model of ``sim.kinect_noise`` (axial noise in distance, incidence and image
radius, lateral noise, flying pixels, wiggling, correlated noise, holes on IR-absorbing
triangles). A mesh may mark triangles IR-absorbing (``add_mesh(..., ir_absorbing=)``: hair)
and vertices deformable (``add_mesh(..., deformable=)``): the triangles touching a deformable
vertex live in a second, small scene that ``set_vertices`` rebuilds (~1.5 ms for 3k
triangles; rebuilding a whole 20k-triangle head took 14 ms), so a face can move at 30 Hz while
the skull's scene stays built.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import check_transform  # noqa: F401 - re-exported
from tmsbot.sim.kinect_cast import (
    board_bbox,
    board_hits,
    cast_mesh,
    corners_bbox,
    intersect,
    sphere_bbox,
    supersample_board_albedo,
)
from tmsbot.sim.kinect_noise import SensorProfile, sensor_profile
from tmsbot.sim.kinect_scene import Board, SceneObjects
from tmsbot.sim.kinect_v2_model import KinectV2Model


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels), OpenCV convention, no distortion."""

    width: int = 512
    height: int = 424
    fx: float = 365.0
    fy: float = 365.0
    cx: float = 255.5
    cy: float = 211.5

    def matrix(self) -> np.ndarray:
        """(3, 3) camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


KINECT_V2 = Intrinsics()


@dataclass(frozen=True)
class KinectNoise:
    """Kinect-v2-like depth errors; all lengths in metres.

    Attributes
    ----------
    sigma_at_1m_m : float
        Standard deviation of the Gaussian depth noise at 1 m; it scales as
        ``(z / 1 m) ** sigma_exponent``.
    sigma_exponent : float
        Growth of the noise with depth (2 = quadratic, as for time-of-flight/structured light).
    max_incidence_deg : float
        Pixels whose surface is seen at a larger angle from its normal return no depth.
    edge_jump_m : float
        A valid pixel with a 4-neighbour farther away by more than this, or with an invalid
        4-neighbour, is dropped (the Kinect's flying-pixel filter at depth edges).
    dropout_prob : float
        Probability that any valid pixel is randomly missing.
    min_range_m, max_range_m : float
        Depth outside this range reads 0.
    ir_noise_rel : float
        Relative Gaussian noise of the IR amplitude.
    """

    sigma_at_1m_m: float = 0.0015
    sigma_exponent: float = 2.0
    max_incidence_deg: float = 78.0
    edge_jump_m: float = 0.02
    dropout_prob: float = 0.002
    min_range_m: float = 0.5
    max_range_m: float = 4.5
    ir_noise_rel: float = 0.01

    @classmethod
    def off(cls) -> KinectNoise:
        """No noise, no dropouts, no incidence or edge filtering; range limits still apply."""
        return cls(
            sigma_at_1m_m=0.0,
            max_incidence_deg=90.0,
            edge_jump_m=np.inf,
            dropout_prob=0.0,
            ir_noise_rel=0.0,
        )

    def sigma_m(self, z_m: np.ndarray) -> np.ndarray:
        """Depth noise standard deviation (m) at depth ``z_m`` (m)."""
        return self.sigma_at_1m_m * np.abs(np.asarray(z_m)) ** self.sigma_exponent


@dataclass
class Frame:
    """One rendered frame.

    Attributes
    ----------
    depth_mm : np.ndarray
        (H, W) uint16 depth in millimetres, 0 = no measurement.
    ir : np.ndarray
        (H, W) uint16 IR amplitude (Lambertian albedo * cos(incidence) / z^2, scaled).
    truth_depth_m : np.ndarray | None
        (H, W) float32 noise-free depth (m) of the nearest surface, 0 where nothing was hit.
    object_ids : np.ndarray | None
        (H, W) int16 index (in insertion order) of the object hit, -1 where nothing was hit.
    truth_absorbing : np.ndarray | None
        (H, W) bool: the pixel's surface absorbs the IR (hair triangles, ``add_mesh``).
    """

    depth_mm: np.ndarray
    ir: np.ndarray
    truth_depth_m: np.ndarray | None = None
    object_ids: np.ndarray | None = None
    truth_absorbing: np.ndarray | None = None


class DepthRenderer(SceneObjects):
    """Renders depth and IR frames of named rigid objects seen from a moving camera.

    Parameters
    ----------
    intrinsics : Intrinsics
        Camera model.
    noise : KinectNoise, SensorProfile or str
        Error model: the simple ``KinectNoise`` (``KinectNoise.off()`` for exact depth, still
        quantised to 1 mm), or a Kinect v2 ``SensorProfile`` of ``sim.kinect_noise``, or the
        name of one (``"ideal"``, ``"nominal"``, ``"harsh"``).
    seed : int
        Noise seed; frame ``k`` (k-th call of ``render``) uses ``default_rng([seed, k])``, so a
        run is repeatable call by call.
    nthreads : int
        Threads open3d may use per cast (0 = all cores). Default 1 keeps a core free.
    ir_supersample : int
        Sub-rays per pixel side for the board's IR albedo (anti-aliasing).
    ir_gain : float
        IR amplitude of a white Lambertian surface seen frontally at 1 m.
    """

    def __init__(
        self,
        intrinsics: Intrinsics = KINECT_V2,
        noise: KinectNoise | SensorProfile | str | None = None,
        seed: int = 0,
        nthreads: int = 1,
        ir_supersample: int = 4,
        ir_gain: float = 20000.0,
    ) -> None:
        self.intrinsics = intrinsics
        if isinstance(noise, str):
            noise = sensor_profile(noise)
        if noise is not None and not isinstance(noise, KinectNoise | SensorProfile):
            raise ValueError(f"noise must be KinectNoise, SensorProfile or a name, got {noise!r}")
        self.noise = KinectNoise() if noise is None else noise
        self.seed = int(seed)
        #: The Kinect v2 model when ``noise`` is a profile, else None (the simple model).
        self.sensor_model = (
            KinectV2Model(
                self.noise, intrinsics.width, intrinsics.height, intrinsics.cx, intrinsics.cy, seed
            )
            if isinstance(self.noise, SensorProfile)
            else None
        )
        self.nthreads = int(nthreads)
        self.ir_supersample = int(ir_supersample)
        self.ir_gain = float(ir_gain)
        super().__init__()
        self._frame_index = 0
        #: Pixel rectangle (u0, u1, v0, v1), exclusive ends, outside which nothing is cast or
        #: measured, or None for the whole image: the clinic's view around the head
        #: (``SimWorld(view_margin_m=...)``). Outside it the depth reads 0, or, with
        #: ``outside_clip_frames`` > 0, one of the last that many whole frames rendered from
        #: this camera pose (see :meth:`render`).
        self.clip: tuple[int, int, int, int] | None = None
        self.outside_clip_frames = 0
        self._outside: tuple[tuple, list[np.ndarray]] | None = None
        k = intrinsics
        u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
        d = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, dtype=float)], -1)
        self._dirs_z1 = d  # (H, W, 3): rays with z = 1, so t along them is depth
        self._dirs_unit = d / np.linalg.norm(d, axis=-1, keepdims=True)
        self._dirs_z1_f32 = d.astype(np.float32)

    # ----- rendering -----------------------------------------------------------------------
    def render(
        self, T_world_cam: np.ndarray, with_truth: bool = True, with_ir: bool = True
    ) -> Frame:
        """Render one frame from camera pose ``T_world_cam`` (4, 4).

        ``with_ir=False`` skips the infrared image (left all zeros), a third of the cost.

        With a ``clip`` and ``outside_clip_frames`` = K > 0, the first K frames from a camera
        pose (and clip and static scene) are rendered whole and kept; after them only the clip
        is cast and measured, and the depth outside it is that of one of the K kept frames,
        drawn at random (the room around the clinic's head view: static, so a whole frame's
        cost, ~17 ms of CPU, is paid K times per camera pose instead of every frame). The
        sensor's noise there is then one of K draws, and its slowly varying field does not
        drift; IR, truth and ids are of the clip only.

        Returns
        -------
        Frame
            Noisy ``depth_mm`` and ``ir``; ``truth_depth_m`` and ``object_ids`` when
            ``with_truth``.
        """
        T_world_cam = check_transform(T_world_cam, "T_world_cam")
        clip, K = self.clip, int(self.outside_clip_frames)
        if clip is None or K <= 0:
            return self._render(T_world_cam, with_truth, with_ir)
        static = [o for o in self._objects.values() if getattr(o, "static", False)]
        key = (T_world_cam.tobytes(), tuple(clip),
               *((o.T_world_obj.tobytes(), o.visible) for o in static))  # fmt: skip
        if self._outside is None or self._outside[0] != key:
            self._outside = (key, [])
        kept = self._outside[1]
        if len(kept) < K:
            self.clip = None
            try:
                frame = self._render(T_world_cam, with_truth, with_ir)
            finally:
                self.clip = clip
            kept.append(frame.depth_mm.copy())
            return frame
        frame = self._render(T_world_cam, with_truth, with_ir)
        pick = np.random.default_rng([self.seed, self._frame_index, 0x0C17]).integers(K)
        depth = kept[pick].copy()
        u0, u1, v0, v1 = clip
        depth[v0:v1, u0:u1] = frame.depth_mm[v0:v1, u0:u1]
        frame.depth_mm = depth
        return frame

    def _render(self, T_world_cam: np.ndarray, with_truth: bool, with_ir: bool) -> Frame:
        """:meth:`render` of the current clip only (the whole image without one)."""
        import open3d as o3d

        k = self.intrinsics
        H, W = k.height, k.width
        T_cam_world = np.linalg.inv(T_world_cam)
        clip = self.clip
        background = self._background(o3d, T_world_cam, T_cam_world)
        if background is not None and clip is not None:
            rect = intersect(background[0], clip)
            background = None if rect is None else (rect, *background[1:])
        depth, normal_cam, albedo, ids, absorbing = self._scratch(H, W, background)
        any_absorbing = background is not None and background[1]
        # pixel rectangle holding every hit
        union = [W, 0, H, 0] if background is None else list(background[0])

        boards: list[tuple[int, Board, np.ndarray, tuple[int, int, int, int]]] = []
        placed = []
        primary = [W, 0, H, 0]  # pixel rectangle of every primary (not occluder-only) object
        for index, obj in enumerate(self._objects.values()):
            if not obj.visible or getattr(obj, "static", False):
                continue
            T_cam_obj = T_cam_world @ obj.T_world_obj
            if isinstance(obj, Board):
                box = board_bbox(k, obj, T_cam_obj)
            else:
                box = corners_bbox(k, obj.corners, T_cam_obj)
                if box == "sphere":
                    centre_cam = T_cam_obj[:3, :3] @ obj.centre + T_cam_obj[:3, 3]
                    box = sphere_bbox(k, centre_cam, obj.radius)
            if box is not None and clip is not None:
                box = intersect(box, clip)
            if box is None:
                continue
            placed.append((index, obj, T_cam_obj, box))
            if not getattr(obj, "occluder_only", False) and getattr(obj, "primary", True):
                primary = [
                    min(primary[0], box[0]),
                    max(primary[1], box[1]),
                    min(primary[2], box[2]),
                    max(primary[3], box[3]),
                ]
        for index, obj, T_cam_obj, box in placed:
            if getattr(obj, "occluder_only", False):
                box = (
                    max(box[0], primary[0]),
                    min(box[1], primary[1]),
                    max(box[2], primary[2]),
                    min(box[3], primary[3]),
                )
                if box[0] >= box[1] or box[2] >= box[3]:
                    continue
            u0, u1, v0, v1 = box
            if isinstance(obj, Board):
                t, n_cam, a = board_hits(obj, T_cam_obj, self._dirs_z1[v0:v1, u0:u1])
                win = depth[v0:v1, u0:u1]
                closer = t < win
                if not closer.any():
                    continue
                win[closer] = t[closer]
                normal_cam[v0:v1, u0:u1][closer] = n_cam
                albedo[v0:v1, u0:u1][closer] = a[closer]
                boards.append((index, obj, T_cam_obj, box))
                ids[v0:v1, u0:u1][closer] = index
                absorbing[v0:v1, u0:u1][closer] = False
            else:
                buffers = (depth, normal_cam, albedo, ids, absorbing)
                if not cast_mesh(
                    o3d, k, self._dirs_z1_f32, self.nthreads, index, obj, T_cam_obj, box, buffers
                ):
                    continue
                any_absorbing |= obj.absorbing is not None
            union = [min(union[0], u0), max(union[1], u1), min(union[2], v0), max(union[3], v1)]

        for index, board, T_cam_obj, box in boards if with_ir else ():
            supersample_board_albedo(
                k, self.ir_supersample, index, board, T_cam_obj, box, ids, albedo
            )

        rng = np.random.default_rng([self.seed, self._frame_index])
        self._frame_index += 1
        depth_mm = np.zeros((H, W), dtype=np.uint16)
        ir = np.zeros((H, W), dtype=np.uint16)
        truth = np.zeros((H, W))
        if union[0] < union[1]:
            u0, u1, v0, v1 = union
            z = depth[v0:v1, u0:u1]
            hit_mask = np.isfinite(z)
            z = np.where(hit_mask, z, 0.0)
            truth[v0:v1, u0:u1] = z
            cos_inc = np.abs(
                np.einsum("hwc,hwc->hw", normal_cam[v0:v1, u0:u1], self._dirs_unit[v0:v1, u0:u1])
            )
            model = self.sensor_model
            if model is None:
                depth_mm[v0:v1, u0:u1] = self._noisy_depth(z, hit_mask, cos_inc, rng)
                if with_ir:
                    ir[v0:v1, u0:u1] = self._ir(z, hit_mask, cos_inc, albedo[v0:v1, u0:u1], rng)
            else:
                ab = absorbing[v0:v1, u0:u1] if any_absorbing else None
                depth_mm[v0:v1, u0:u1] = model.depth_mm(
                    z, hit_mask, cos_inc, ab, (u0, u1, v0, v1), rng
                )
                if with_ir:
                    ir[v0:v1, u0:u1] = model.ir(
                        z, hit_mask, cos_inc, albedo[v0:v1, u0:u1], ab, self.ir_gain, rng
                    )
        self._dirty = union if union[0] < union[1] else None
        if not with_truth:
            return Frame(depth_mm, ir)
        return Frame(depth_mm, ir, truth.astype(np.float32), ids.copy(), absorbing.copy())

    def _background(self, o3d, T_world_cam: np.ndarray, T_cam_world: np.ndarray):
        """The static meshes' hits from this camera, cast once and cached: ``(rectangle,
        any_absorbing, (depth, normal_cam, albedo, ids, absorbing))`` or None without any
        visible static mesh."""
        static = [
            (i, o) for i, o in enumerate(self._objects.values()) if getattr(o, "static", False)
        ]
        if not any(o.visible for _, o in static):
            return None
        key = (T_world_cam.tobytes(), *((o.T_world_obj.tobytes(), o.visible) for _, o in static))
        cached = getattr(self, "_background_cache", None)
        if cached is not None and cached[0] == key:
            return cached[1]
        k = self.intrinsics
        H, W = k.height, k.width
        buffers = (
            np.full((H, W), np.inf),
            np.zeros((H, W, 3)),
            np.zeros((H, W)),
            np.full((H, W), -1, dtype=np.int16),
            np.zeros((H, W), dtype=bool),
        )
        union = [W, 0, H, 0]
        any_absorbing = False
        for index, obj in static:
            if not obj.visible:
                continue
            T_cam_obj = T_cam_world @ obj.T_world_obj
            box = corners_bbox(k, obj.corners, T_cam_obj)
            if box == "sphere":
                centre_cam = T_cam_obj[:3, :3] @ obj.centre + T_cam_obj[:3, 3]
                box = sphere_bbox(k, centre_cam, obj.radius)
            if box is None or not cast_mesh(
                o3d, k, self._dirs_z1_f32, self.nthreads, index, obj, T_cam_obj, box, buffers
            ):
                continue
            any_absorbing |= obj.absorbing is not None
            u0, u1, v0, v1 = box
            union = [min(union[0], u0), max(union[1], u1), min(union[2], v0), max(union[3], v1)]
        result = (tuple(union), any_absorbing, buffers) if union[0] < union[1] else None
        self._background_cache = (key, result)
        return result

    def _scratch(self, H: int, W: int, background=None):
        """Per-frame buffers, reused: only the rectangle the last frame wrote is reset (clearing
        ~10 MB of full-size buffers cost more than casting the head's rays), then the static
        background's rectangle is copied in from its cache."""
        if getattr(self, "_buffers", None) is None:
            self._buffers = (
                np.full((H, W), np.inf),
                np.zeros((H, W, 3)),
                np.zeros((H, W)),
                np.full((H, W), -1, dtype=np.int16),
                np.zeros((H, W), dtype=bool),
            )
            self._dirty = None
        depth, normal_cam, albedo, ids, absorbing = self._buffers
        if self._dirty is not None:
            u0, u1, v0, v1 = self._dirty
            if background is not None:
                b0, b1, c0, c1 = background[0]
                if b0 <= u0 and u1 <= b1 and c0 <= v0 and v1 <= c1:
                    u0 = u1  # the copy below overwrites it all
            depth[v0:v1, u0:u1] = np.inf
            normal_cam[v0:v1, u0:u1] = 0.0
            albedo[v0:v1, u0:u1] = 0.0
            ids[v0:v1, u0:u1] = -1
            absorbing[v0:v1, u0:u1] = False
        if background is not None:
            u0, u1, v0, v1 = background[0]
            for buf, cached in zip(self._buffers, background[2], strict=True):
                buf[v0:v1, u0:u1] = cached[v0:v1, u0:u1]
        return self._buffers

    def _noisy_depth(self, truth, hit_mask, cos_inc, rng) -> np.ndarray:
        nz = self.noise
        valid = hit_mask.copy()
        if nz.max_incidence_deg < 90.0:
            valid &= cos_inc >= np.cos(np.radians(nz.max_incidence_deg))
        if np.isfinite(nz.edge_jump_m):
            z = np.where(valid, truth, 1e9)
            pad = np.pad(z, 1, constant_values=1e9)
            edge = np.zeros_like(valid)
            for neighbour in (pad[:-2, 1:-1], pad[2:, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:]):
                edge |= neighbour - z > nz.edge_jump_m  # invalid neighbours (1e9) count too
            valid &= ~edge
        # Random numbers only for the measured pixels: a small head costs little noise.
        if nz.dropout_prob > 0.0:
            valid[valid] = rng.random(int(valid.sum())) >= nz.dropout_prob
        z = truth[valid]
        if nz.sigma_at_1m_m > 0.0:
            z = z + rng.standard_normal(z.size) * nz.sigma_m(z)
        in_range = (z >= nz.min_range_m) & (z <= nz.max_range_m)
        out = np.zeros(truth.shape, dtype=np.uint16)
        out[valid] = np.where(in_range, np.rint(z * 1000.0), 0.0).astype(np.uint16)
        return out

    def _ir(self, truth, hit_mask, cos_inc, albedo, rng) -> np.ndarray:
        amp = self.ir_gain * albedo[hit_mask] * cos_inc[hit_mask] / truth[hit_mask] ** 2
        if self.noise.ir_noise_rel > 0.0:
            amp = amp * (1.0 + self.noise.ir_noise_rel * rng.standard_normal(amp.size))
        out = np.zeros(truth.shape, dtype=np.uint16)
        out[hit_mask] = np.clip(np.rint(amp), 0, 65535).astype(np.uint16)
        return out
