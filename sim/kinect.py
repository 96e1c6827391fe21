"""Kinect-v2-like depth and IR rendering of rigid meshes and a checkerboard by ray casting.

Camera convention is OpenCV's: x right, y down, z forward; pixel (u, v) has its centre at
integer coordinates, so the ray through it is ``((u - cx) / fx, (v - cy) / fy, 1)``. Depth is
the z coordinate of the hit (not the ray length), as a Kinect reports it.

Rendering: each mesh lives in its own static open3d ``RaycastingScene`` in its own object frame.
Per frame and per object, only the pixels inside the image rectangle bounding the projection of
the object's bounding sphere are cast, with the rays transformed into the object frame; the
nearest hit over objects wins. Moving a rigid object therefore costs nothing (no BVH rebuild),
and a head 1 m away costs ~7k rays instead of 217k. The checkerboard plate is intersected
analytically and its IR albedo super-sampled, so corner detection sees anti-aliased edges.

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

from dataclasses import dataclass, field

import numpy as np

from tmsbot.schemas.geometry import check_transform  # noqa: F401 - re-exported
from tmsbot.sim.kinect_noise import SensorProfile, sensor_profile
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


def _intersect(a, b) -> tuple[int, int, int, int] | None:
    """The overlap of pixel rectangles ``a`` and ``b`` (u0, u1, v0, v1), None if empty."""
    u0, u1, v0, v1 = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
    return None if u0 >= u1 or v0 >= v1 else (u0, u1, v0, v1)


def _box_corners(vertices: np.ndarray) -> np.ndarray:
    lo, hi = vertices.min(0), vertices.max(0)
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


def _raycasting_scene(vertices: np.ndarray, triangles: np.ndarray):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32)),
    )
    return scene


@dataclass
class _Part:
    """A sub-mesh with its own scene: ``triangles`` index the sub-mesh's ``vertex_index``."""

    scene: object
    corners: np.ndarray  # (8, 3) bounding box corners, object frame
    triangle_index: np.ndarray | None  # (f,) original triangle of each sub-mesh triangle
    vertex_index: np.ndarray | None = None  # (v,) original vertex of each sub-mesh vertex
    triangles: np.ndarray | None = None  # (f, 3) into vertex_index


@dataclass
class _Mesh:
    scene: object
    centre: np.ndarray  # bounding sphere centre, object frame
    radius: float
    corners: np.ndarray  # (8, 3) axis-aligned bounding box corners, object frame
    albedo: float
    T_world_obj: np.ndarray = field(default_factory=lambda: np.eye(4))
    visible: bool = True
    #: Cast only where it can hide a primary object (see ``DepthRenderer.add_mesh``).
    occluder_only: bool = False
    #: Part of the cached static background (see ``DepthRenderer.add_mesh``).
    static: bool = False
    #: Widens the rectangle occluder-only meshes are cast in (see ``DepthRenderer.add_mesh``).
    primary: bool = True
    #: (F,) bool: triangles that absorb the IR (hair), or None.
    absorbing: np.ndarray | None = None
    #: Rigid part (``scene``) and, for a mesh with deformable vertices, the deformable part.
    parts: list[_Part] = field(default_factory=list)
    vertices: np.ndarray | None = None  # (V, 3) current vertices, kept for deformable meshes
    deformable: np.ndarray | None = None  # (V,) bool


@dataclass
class _Board:
    cols: int
    rows: int
    square_m: float
    margin_m: float
    albedo_black: float
    albedo_white: float
    albedo_back: float
    T_world_obj: np.ndarray = field(default_factory=lambda: np.eye(4))
    visible: bool = True

    @property
    def half_size(self) -> tuple[float, float]:
        return (
            0.5 * self.cols * self.square_m + self.margin_m,
            0.5 * self.rows * self.square_m + self.margin_m,
        )


def board_inner_corners(board_cols: int, board_rows: int, square_m: float) -> np.ndarray:
    """Inner checkerboard corners in the board frame, row-major (x fastest).

    The board frame has its origin at the centre of the plate, x along the ``board_cols``
    squares, y along the ``board_rows`` squares, z out of the printed face.

    Returns
    -------
    np.ndarray
        ((board_cols - 1) * (board_rows - 1), 3) float64, metres.
    """
    nx, ny = board_cols - 1, board_rows - 1
    xs = (np.arange(nx) - 0.5 * (nx - 1)) * square_m
    ys = (np.arange(ny) - 0.5 * (ny - 1)) * square_m
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)


class DepthRenderer:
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
        self._objects: dict[str, _Mesh | _Board] = {}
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

    # ----- scene content -------------------------------------------------------------------
    def add_mesh(
        self,
        name: str,
        vertices: np.ndarray,
        triangles: np.ndarray,
        albedo: float = 0.6,
        occluder_only: bool = False,
        ir_absorbing: np.ndarray | None = None,
        deformable: np.ndarray | None = None,
        static: bool = False,
        primary: bool = True,
    ) -> None:
        """Add a triangle mesh in its own frame (vertices (V, 3) m, triangles (F, 3)).

        ``occluder_only``: the mesh is ray-cast only inside the pixel rectangle of the other
        (primary) objects, where it can hide them; elsewhere the image does not show it. The
        arm's links are such occluders: casting them over the whole image tripled the render
        time, and nothing downstream looks at the arm outside the head and board.

        ``ir_absorbing``: (F,) bool, triangles that absorb the IR (dark hair); the Kinect v2
        model makes holes there and the IR image shows them dark. ``deformable``: (V,) bool,
        vertices that ``set_vertices`` may move (a jaw, cheeks); the triangles touching them
        are kept in their own small scene, rebuilt on each ``set_vertices``.

        ``static``: the mesh belongs to the background (a room's walls, a chair): the static
        meshes are cast together once per camera pose (and their own poses and visibility) and
        their hits cached; each frame starts from that cache and casts only the other objects.
        A room filling the image cost ~60 ms a frame to cast; from the cache it is a copy.
        A static mesh does not widen the rectangle the occluder-only meshes are cast in.

        ``primary=False``: a moving mesh that does not widen that rectangle either (a torso
        below the head: the arm is drawn where it can hide the head and the coil, as in the
        empty scene; casting the links over the torso too cost ~5 ms a frame).
        """
        vertices = np.asarray(vertices, dtype=np.float64)
        triangles = np.asarray(triangles)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
            raise ValueError(f"vertices must be (V, 3), got {vertices.shape}")
        if triangles.ndim != 2 or triangles.shape[1] != 3 or len(triangles) == 0:
            raise ValueError(f"triangles must be (F, 3), got {triangles.shape}")
        if triangles.min() < 0 or triangles.max() >= len(vertices):
            raise ValueError("triangles index outside vertices")
        if name in self._objects:
            raise ValueError(f"object {name!r} already exists")
        if ir_absorbing is not None:
            ir_absorbing = np.asarray(ir_absorbing, dtype=bool)
            if ir_absorbing.shape != (len(triangles),):
                raise ValueError(
                    f"ir_absorbing must be ({len(triangles)},), got {ir_absorbing.shape}"
                )
            if not ir_absorbing.any():
                ir_absorbing = None
        mesh = _Mesh(
            None,
            np.zeros(3),
            0.0,
            _box_corners(vertices),
            float(albedo),
            occluder_only=bool(occluder_only),
            absorbing=ir_absorbing,
        )
        if static and deformable is not None:
            raise ValueError("a static mesh cannot have deformable vertices")
        mesh.static = bool(static)
        mesh.primary = bool(primary) and not mesh.static
        if deformable is not None:
            deformable = np.asarray(deformable, dtype=bool)
            if deformable.shape != (len(vertices),):
                raise ValueError(f"deformable must be ({len(vertices)},), got {deformable.shape}")
            if not deformable.any():
                deformable = None
        if deformable is None:
            mesh.parts = [_Part(_raycasting_scene(vertices, triangles), mesh.corners, None)]
        else:
            moving = deformable[triangles].any(axis=1)
            rigid_t = np.nonzero(~moving)[0]
            face_t = np.nonzero(moving)[0]
            vertex_index, local = np.unique(triangles[face_t], return_inverse=True)
            local = local.reshape(-1, 3)
            # A mesh whose every triangle moves (a skinned neck) has no rigid part.
            rigid = (
                [
                    _Part(
                        _raycasting_scene(vertices, triangles[rigid_t]),
                        _box_corners(vertices[np.unique(triangles[rigid_t])]),
                        rigid_t,
                    )
                ]
                if len(rigid_t)
                else []
            )
            mesh.parts = [
                *rigid,
                _Part(
                    _raycasting_scene(vertices[vertex_index], local),
                    _box_corners(vertices[vertex_index]),
                    face_t,
                    vertex_index,
                    local,
                ),
            ]
            mesh.vertices = vertices.copy()
            mesh.deformable = deformable
        mesh.scene = mesh.parts[0].scene
        self._set_bounds(mesh, vertices)
        self._objects[name] = mesh

    @staticmethod
    def _set_bounds(mesh: _Mesh, vertices: np.ndarray) -> None:
        lo, hi = vertices.min(0), vertices.max(0)
        mesh.centre = 0.5 * (lo + hi)
        mesh.radius = float(np.linalg.norm(vertices - mesh.centre, axis=1).max()) * 1.001 + 1e-6
        mesh.corners = _box_corners(vertices)

    def set_vertices(self, name: str, vertices: np.ndarray) -> None:
        """Move the deformable vertices of mesh ``name`` (added with ``deformable=``).

        ``vertices`` is the full (V, 3) array in the object frame; entries of rigid vertices
        are ignored (they stay where ``add_mesh`` put them). Rebuilds only the deformable
        part's scene.

        Raises
        ------
        ValueError
            If the mesh has no deformable vertices or ``vertices`` has the wrong shape.
        """
        mesh = self._get(name)
        if not isinstance(mesh, _Mesh) or mesh.deformable is None:
            raise ValueError(f"object {name!r} has no deformable vertices (add_mesh deformable=)")
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.shape != mesh.vertices.shape:
            raise ValueError(f"vertices must be {mesh.vertices.shape}, got {vertices.shape}")
        mesh.vertices[mesh.deformable] = vertices[mesh.deformable]
        face = mesh.parts[-1]
        moved = mesh.vertices[face.vertex_index]
        face.scene = _raycasting_scene(moved, face.triangles)
        face.corners = _box_corners(moved)
        self._set_bounds(mesh, mesh.vertices)

    def add_plane_board(
        self,
        name: str,
        board_cols: int,
        board_rows: int,
        square_m: float,
        margin_m: float,
        albedo_black: float = 0.05,
        albedo_white: float = 0.9,
        albedo_back: float = 0.5,
    ) -> None:
        """Add a checkerboard plate (zero thickness) in its own frame.

        ``board_cols`` x ``board_rows`` squares (so ``(cols - 1) x (rows - 1)`` inner corners,
        see ``board_inner_corners``) of ``square_m`` metres, with a white margin of
        ``margin_m`` around them. The square at the most negative x and y is black. The back
        face (seen from -z) is uniform grey.
        """
        if board_cols < 2 or board_rows < 2:
            raise ValueError(f"board needs >= 2 x 2 squares, got {board_cols} x {board_rows}")
        if not square_m > 0.0 or not margin_m >= 0.0:
            raise ValueError(f"square_m must be > 0 and margin_m >= 0, got {square_m}, {margin_m}")
        if name in self._objects:
            raise ValueError(f"object {name!r} already exists")
        self._objects[name] = _Board(
            int(board_cols),
            int(board_rows),
            float(square_m),
            float(margin_m),
            albedo_black,
            albedo_white,
            albedo_back,
        )

    def set_pose(self, name: str, T_world_obj: np.ndarray) -> None:
        """Place object ``name`` at ``T_world_obj`` (4, 4)."""
        self._get(name).T_world_obj = check_transform(T_world_obj, "T_world_obj").copy()

    def set_visible(self, name: str, visible: bool) -> None:
        """Show or hide object ``name``."""
        self._get(name).visible = bool(visible)

    @property
    def names(self) -> list[str]:
        """Object names in insertion order (the ``Frame.object_ids`` indices)."""
        return list(self._objects)

    def _get(self, name: str) -> _Mesh | _Board:
        if name not in self._objects:
            raise ValueError(f"unknown object {name!r}; known: {list(self._objects)}")
        return self._objects[name]

    # ----- rendering -----------------------------------------------------------------------
    def _bbox(self, centre_cam: np.ndarray, radius: float) -> tuple[int, int, int, int] | None:
        """Conservative pixel rectangle (u0, u1, v0, v1) (exclusive ends) of a sphere."""
        k = self.intrinsics
        x, y, z = centre_cam
        if z + radius <= 1e-6:
            return None  # entirely behind the camera
        if z - radius <= 1e-3:
            return 0, k.width, 0, k.height
        zs = np.array([z - radius, z + radius])
        xs = np.array([x - radius, x + radius])
        ys = np.array([y - radius, y + radius])
        ratio_x = (xs[:, None] / zs[None, :]).ravel()
        ratio_y = (ys[:, None] / zs[None, :]).ravel()
        u0 = int(np.floor(k.cx + k.fx * ratio_x.min()))
        u1 = int(np.ceil(k.cx + k.fx * ratio_x.max())) + 1
        v0 = int(np.floor(k.cy + k.fy * ratio_y.min()))
        v1 = int(np.ceil(k.cy + k.fy * ratio_y.max())) + 1
        u0, v0 = max(u0, 0), max(v0, 0)
        u1, v1 = min(u1, k.width), min(v1, k.height)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, u1, v0, v1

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
            rect = _intersect(background[0], clip)
            background = None if rect is None else (rect, *background[1:])
        depth, normal_cam, albedo, ids, absorbing = self._scratch(H, W, background)
        any_absorbing = background is not None and background[1]
        # pixel rectangle holding every hit
        union = [W, 0, H, 0] if background is None else list(background[0])

        boards: list[tuple[int, _Board, np.ndarray, tuple[int, int, int, int]]] = []
        placed = []
        primary = [W, 0, H, 0]  # pixel rectangle of every primary (not occluder-only) object
        for index, obj in enumerate(self._objects.values()):
            if not obj.visible or getattr(obj, "static", False):
                continue
            T_cam_obj = T_cam_world @ obj.T_world_obj
            if isinstance(obj, _Board):
                box = self._board_bbox(obj, T_cam_obj)
            else:
                box = self._corners_bbox(obj.corners, T_cam_obj)
                if box == "sphere":
                    centre_cam = T_cam_obj[:3, :3] @ obj.centre + T_cam_obj[:3, 3]
                    box = self._bbox(centre_cam, obj.radius)
            if box is not None and clip is not None:
                box = _intersect(box, clip)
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
            if isinstance(obj, _Board):
                t, n_cam, a = self._board_hits(obj, T_cam_obj, self._dirs_z1[v0:v1, u0:u1])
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
                if not self._cast_mesh(o3d, index, obj, T_cam_obj, box, buffers):
                    continue
                any_absorbing |= obj.absorbing is not None
            union = [min(union[0], u0), max(union[1], u1), min(union[2], v0), max(union[3], v1)]

        for index, board, T_cam_obj, box in boards if with_ir else ():
            self._supersample_board_albedo(index, board, T_cam_obj, box, ids, albedo)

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
        H, W = self.intrinsics.height, self.intrinsics.width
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
            box = self._corners_bbox(obj.corners, T_cam_obj)
            if box == "sphere":
                centre_cam = T_cam_obj[:3, :3] @ obj.centre + T_cam_obj[:3, 3]
                box = self._bbox(centre_cam, obj.radius)
            if box is None or not self._cast_mesh(o3d, index, obj, T_cam_obj, box, buffers):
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

    def _cast_mesh(self, o3d, index, mesh: _Mesh, T_cam_obj, box, buffers) -> bool:
        """Cast mesh ``mesh``'s parts over pixel rectangle ``box`` and keep the nearer hits in
        ``buffers`` (depth, normal_cam, albedo, ids, absorbing); True if any pixel was won."""
        depth, normal_cam, albedo, ids, absorbing = buffers
        T_obj_cam = np.linalg.inv(T_cam_obj)
        R_obj_cam = T_obj_cam[:3, :3].T.astype(np.float32)
        won = False
        for part in mesh.parts:
            u0, u1, v0, v1 = box
            if len(mesh.parts) > 1:
                sub = self._corners_bbox(part.corners, T_cam_obj)
                if sub is None:
                    continue
                if sub != "sphere":
                    u0, u1 = max(u0, sub[0]), min(u1, sub[1])
                    v0, v1 = max(v0, sub[2]), min(v1, sub[3])
                    if u0 >= u1 or v0 >= v1:
                        continue
            rays = np.empty((v1 - v0, u1 - u0, 6), dtype=np.float32)
            rays[..., :3] = T_obj_cam[:3, 3]
            rays[..., 3:] = self._dirs_z1_f32[v0:v1, u0:u1] @ R_obj_cam
            hit = part.scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.nthreads)
            t = hit["t_hit"].numpy()  # in units of the z = 1 ray: depth directly
            win = depth[v0:v1, u0:u1]
            closer = t < win
            if not closer.any():
                continue
            won = True
            win[closer] = t[closer]
            n_obj = hit["primitive_normals"].numpy()[closer]
            normal_cam[v0:v1, u0:u1][closer] = n_obj @ T_cam_obj[:3, :3].T
            albedo[v0:v1, u0:u1][closer] = mesh.albedo
            ids[v0:v1, u0:u1][closer] = index
            if mesh.absorbing is not None:
                prim = hit["primitive_ids"].numpy()[closer].astype(np.int64)
                if part.triangle_index is not None:
                    prim = part.triangle_index[prim]
                absorbing[v0:v1, u0:u1][closer] = mesh.absorbing[prim]
            else:
                absorbing[v0:v1, u0:u1][closer] = False
        return won

    def _board_bbox(self, board: _Board, T_cam_obj: np.ndarray):
        hx, hy = board.half_size
        corners = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
        box = self._corners_bbox(corners, T_cam_obj)
        if box == "sphere":
            return 0, self.intrinsics.width, 0, self.intrinsics.height
        return box

    def _corners_bbox(self, corners: np.ndarray, T_cam_obj: np.ndarray):
        """Pixel rectangle of the convex hull of ``corners`` (object frame); ``"sphere"`` when
        some corner is not in front of the camera (the caller falls back), None when all are
        behind it."""
        pc = corners @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
        k = self.intrinsics
        if np.all(pc[:, 2] <= 1e-6):
            return None
        if np.any(pc[:, 2] <= 1e-3):
            return "sphere"
        u = k.cx + k.fx * pc[:, 0] / pc[:, 2]
        v = k.cy + k.fy * pc[:, 1] / pc[:, 2]
        u0, u1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, k.width)
        v0, v1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())) + 1, k.height)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, u1, v0, v1

    def _board_hits(self, board: _Board, T_cam_obj: np.ndarray, d: np.ndarray):
        """Depth (inf = miss), camera-frame normal (3,) and centre albedo for rays ``d``."""
        n = T_cam_obj[:3, 2]
        p0 = T_cam_obj[:3, 3]
        denom = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (p0 @ n) / denom  # depth, since rays have z = 1
        ok = np.isfinite(t) & (t > 1e-6)
        pts = d * np.where(ok, t, 0.0)[..., None] - p0
        lx = pts @ T_cam_obj[:3, 0]
        ly = pts @ T_cam_obj[:3, 1]
        hx, hy = board.half_size
        ok &= (np.abs(lx) <= hx) & (np.abs(ly) <= hy)
        if p0 @ n < 0.0:  # camera on the printed (+z) side
            a = self._board_albedo(board, lx, ly)
        else:
            a = np.full(t.shape, board.albedo_back)
        return np.where(ok, t, np.inf), n, a

    @staticmethod
    def _board_albedo(board: _Board, lx: np.ndarray, ly: np.ndarray) -> np.ndarray:
        ix = np.floor((lx + 0.5 * board.cols * board.square_m) / board.square_m)
        iy = np.floor((ly + 0.5 * board.rows * board.square_m) / board.square_m)
        inside = (ix >= 0) & (ix < board.cols) & (iy >= 0) & (iy < board.rows)
        black = inside & ((ix + iy) % 2 == 0)
        return np.where(black, board.albedo_black, board.albedo_white)

    def _supersample_board_albedo(self, index, board, T_cam_obj, box, ids, albedo):
        """Replace the albedo of board pixels near an albedo edge by a s x s sub-ray mean."""
        s = self.ir_supersample
        n, p0 = T_cam_obj[:3, 2], T_cam_obj[:3, 3]
        if s <= 1 or p0 @ n >= 0.0:
            return  # back face towards the camera: uniform, nothing to anti-alias
        u0, u1, v0, v1 = box
        mask = ids[v0:v1, u0:u1] == index
        a = np.pad(albedo[v0:v1, u0:u1], 1, mode="edge")
        m = np.pad(mask, 1, constant_values=False)
        centre = a[1:-1, 1:-1]
        edge = np.zeros_like(mask)
        for dv in (-1, 0, 1):
            for du in (-1, 0, 1):
                sl = (slice(1 + dv, a.shape[0] - 1 + dv), slice(1 + du, a.shape[1] - 1 + du))
                edge |= (a[sl] != centre) | ~m[sl]
        edge &= mask
        if not edge.any():
            return
        k = self.intrinsics
        vs, us = np.nonzero(edge)
        vs, us = vs + v0, us + u0
        offs = (np.arange(s) + 0.5) / s - 0.5
        ou, ov = np.meshgrid(offs, offs)
        uu = us[:, None] + ou.ravel()[None, :]
        vv = vs[:, None] + ov.ravel()[None, :]
        d = np.stack([(uu - k.cx) / k.fx, (vv - k.cy) / k.fy, np.ones_like(uu)], -1)
        t = (p0 @ n) / (d @ n)
        pts = d * t[..., None] - p0
        lx = pts @ T_cam_obj[:3, 0]
        ly = pts @ T_cam_obj[:3, 1]
        hx, hy = board.half_size
        sub = self._board_albedo(board, lx, ly)
        # Sub-rays off the plate see whatever lies behind; approximate it by the background (0).
        sub = np.where((np.abs(lx) <= hx) & (np.abs(ly) <= hy), sub, 0.0)
        albedo[vs, us] = sub.mean(axis=1)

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
