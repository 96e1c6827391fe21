"""The objects a ``sim.kinect.DepthRenderer`` sees: triangle meshes (each in ray-casting scenes
of its rigid part and its deformable part) and checkerboard plates, named, posed in the world and
shown or hidden."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tmsbot.schemas.geometry import check_transform


def box_corners(vertices: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the axis-aligned bounding box of ``vertices`` (V, 3)."""
    lo, hi = vertices.min(0), vertices.max(0)
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


def raycasting_scene(vertices: np.ndarray, triangles: np.ndarray):
    """An open3d ``RaycastingScene`` of one triangle mesh (vertices (V, 3), triangles (F, 3))."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32)),
    )
    return scene


@dataclass
class MeshPart:
    """A sub-mesh with its own scene: ``triangles`` index the sub-mesh's ``vertex_index``."""

    scene: object
    corners: np.ndarray  # (8, 3) bounding box corners, object frame
    triangle_index: np.ndarray | None  # (f,) original triangle of each sub-mesh triangle
    vertex_index: np.ndarray | None = None  # (v,) original vertex of each sub-mesh vertex
    triangles: np.ndarray | None = None  # (f, 3) into vertex_index


@dataclass
class Mesh:
    """A triangle mesh object: its scenes (parts), bounds, albedo, pose and flags."""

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
    parts: list[MeshPart] = field(default_factory=list)
    vertices: np.ndarray | None = None  # (V, 3) current vertices, kept for deformable meshes
    deformable: np.ndarray | None = None  # (V,) bool


@dataclass
class Board:
    """A checkerboard plate object (``DepthRenderer.add_plane_board``), lengths in metres."""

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


class SceneObjects:
    """The renderer's named objects in insertion order (the ``Frame.object_ids`` indices):
    what to add, move, deform, show or hide; :class:`~tmsbot.sim.kinect.DepthRenderer` renders
    them."""

    def __init__(self) -> None:
        self._objects: dict[str, Mesh | Board] = {}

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
        mesh = Mesh(
            None,
            np.zeros(3),
            0.0,
            box_corners(vertices),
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
            mesh.parts = [MeshPart(raycasting_scene(vertices, triangles), mesh.corners, None)]
        else:
            moving = deformable[triangles].any(axis=1)
            rigid_t = np.nonzero(~moving)[0]
            face_t = np.nonzero(moving)[0]
            vertex_index, local = np.unique(triangles[face_t], return_inverse=True)
            local = local.reshape(-1, 3)
            # A mesh whose every triangle moves (a skinned neck) has no rigid part.
            rigid = (
                [
                    MeshPart(
                        raycasting_scene(vertices, triangles[rigid_t]),
                        box_corners(vertices[np.unique(triangles[rigid_t])]),
                        rigid_t,
                    )
                ]
                if len(rigid_t)
                else []
            )
            mesh.parts = [
                *rigid,
                MeshPart(
                    raycasting_scene(vertices[vertex_index], local),
                    box_corners(vertices[vertex_index]),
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
    def _set_bounds(mesh: Mesh, vertices: np.ndarray) -> None:
        lo, hi = vertices.min(0), vertices.max(0)
        mesh.centre = 0.5 * (lo + hi)
        mesh.radius = float(np.linalg.norm(vertices - mesh.centre, axis=1).max()) * 1.001 + 1e-6
        mesh.corners = box_corners(vertices)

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
        if not isinstance(mesh, Mesh) or mesh.deformable is None:
            raise ValueError(f"object {name!r} has no deformable vertices (add_mesh deformable=)")
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.shape != mesh.vertices.shape:
            raise ValueError(f"vertices must be {mesh.vertices.shape}, got {vertices.shape}")
        mesh.vertices[mesh.deformable] = vertices[mesh.deformable]
        face = mesh.parts[-1]
        moved = mesh.vertices[face.vertex_index]
        face.scene = raycasting_scene(moved, face.triangles)
        face.corners = box_corners(moved)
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
        self._objects[name] = Board(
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

    def _get(self, name: str) -> Mesh | Board:
        if name not in self._objects:
            raise ValueError(f"unknown object {name!r}; known: {list(self._objects)}")
        return self._objects[name]
