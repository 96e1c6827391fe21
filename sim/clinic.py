"""A seated patient in a TMS room around the simulated head: torso, neck, chair with headrest,
walls, floor, door frame, cabinet and a cart, seeded, with the torso's breathing and drift.

Frames. Everything is laid out in the *seat frame* S, the head frame at rest (``T_world_head0``,
the pose the patient sits in: +x toward the nose, +y toward the left ear, +z up, origin at the
head centre), then placed in the world (the robot base frame of ``sim.world``). The head itself
is not part of the scene: it moves with its motion profile, and the pose truth stays the head's.

What moves. The torso drifts slowly on its own (a sum of slow sinusoids, a few mm and a few
tenths of a degree, periods of 15-60 s) and breathes (chest forward, shoulders up, a few mm at
0.2-0.3 Hz), whatever the head does. The neck is a tube skinned between the torso (its bottom
rings) and the head (its top rings, inside the skull), its vertices recomputed each frame
(``DepthRenderer.set_vertices``), so a head that turns or nods bends the neck and leaves the
torso where it is. The chair, its headrest (its pad touching the back of the head at rest),
the walls, the floor, the door frame, the cabinet and the cart are static.

The dimensions are drawn in ``sim.clinic_layout``, the meshes built by ``sim.clinic_meshes``;
``sim.clinic_rig`` renders the scene around a head for tests and benches, and
``sim.world.SimWorld(scene="clinic")`` adds it to the full rig.
"""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import check_transform, invert
from tmsbot.sim.clinic_layout import ClinicLayout
from tmsbot.sim.clinic_meshes import box_mesh, grid_triangles, smoothstep, torso_mesh, tube_rest

#: Scene names the ``scene`` setting takes.
SCENES = ("empty", "clinic")

#: Element -> the renderer objects that make it (names ``clinic:<object>``).
ELEMENTS: dict[str, tuple[str, ...]] = {
    "torso": ("torso",),
    "neck": ("neck",),
    "chair": ("backrest", "seat", "armrest_left", "armrest_right", "headrest_post"),
    "headrest": ("headrest",),
    "wall": ("wall_back", "wall_side"),
    "floor": ("floor",),
    "door": ("door_post_left", "door_post_right", "door_lintel"),
    "cabinet": ("cabinet",),
    "cart": ("cart_top", "cart_box"),
}
#: Objects that move every frame (the rest is static).
MOVING = ("torso", "neck")
PREFIX = "clinic:"


def check_scene(name: str) -> str:
    """``name`` if it is a known scene, else a ValueError naming the choices."""
    if name not in SCENES:
        raise ValueError(f"scene must be one of {list(SCENES)}, got {name!r}")
    return name


def _rotvec_matrix(r: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(r))
    if angle < 1e-15:
        return np.eye(3)
    k = r / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


# ----- the scene ---------------------------------------------------------------------------
class ClinicScene:
    """The clinic's meshes and motion around one head.

    Parameters
    ----------
    layout : ClinicLayout
        Dimensions (``clinic_layout(seed)``).
    head_vertices : (V, 3) float
        The head's rest vertices, head frame (m): the headrest is placed to touch them.
    T_world_head0 : (4, 4)
        The head at rest (the seat frame S) in the world.
    T_world_cam : (4, 4)
        The camera (OpenCV axes) in the world, for the cabinet's placement at its depth.
    intrinsics : sim.kinect.Intrinsics
        The camera's, for the same.
    """

    def __init__(self, layout: ClinicLayout, head_vertices, T_world_head0, T_world_cam, intrinsics):
        self.layout = L = layout
        self.T_world_seat = check_transform(T_world_head0, "T_world_head0")
        T_world_cam = check_transform(T_world_cam, "T_world_cam")
        head_vertices = np.asarray(head_vertices, dtype=float)
        if head_vertices.ndim != 2 or head_vertices.shape[1] != 3:
            raise ValueError(f"head_vertices must be (V, 3), got {head_vertices.shape}")
        #: name -> (vertices (V, 3) in the object frame, triangles, albedo, T_seat_obj)
        self.meshes: dict[str, tuple[np.ndarray, np.ndarray, float, np.ndarray]] = {}

        # Torso: its frame at the superellipsoid's centre, leaning back about y.
        hx, hy, hz = L.torso_half_m
        self._torso_centre = np.array([L.chest_front_m - hx, 0.0, L.torso_top_m - hz])
        R_lean = _rotvec_matrix(np.array([0.0, -L.torso_lean_rad, 0.0]))
        self.T_seat_torso0 = _pose(R_lean, self._torso_centre)
        tv, tf = torso_mesh(L.torso_half_m)
        self._torso_rest = tv
        # Breathing: the chest's front moves forward, the shoulders' top moves up.
        front = smoothstep(tv[:, 0] / hx, 0.0, 0.8) * smoothstep(tv[:, 2] / hz, -0.6, 0.3)
        top = smoothstep(tv[:, 2] / hz, 0.4, 0.95)
        self._breath_dir = np.stack(
            [L.breath_chest_m * front, 0 * front, L.breath_shoulder_m * top], -1
        )
        self.meshes["torso"] = (tv, tf, 0.55, self.T_seat_torso0)

        # Neck: rings from inside the torso's top to inside the head's bottom; weights 0 (torso)
        # to 1 (head) between the shoulders and the head's lowest point.
        z_head_bottom = float(head_vertices[:, 2].min())
        z_top_in_head = 0.5 * z_head_bottom  # well inside the skull, above the jaw's underside
        z_bot = L.torso_top_m - 0.05
        z_rings = np.linspace(z_bot, z_top_in_head, 10)
        self._neck_rest = tube_rest(np.array([-0.015, 0.0]), L.neck_radii_m, z_rings)
        self._neck_weight = smoothstep(self._neck_rest[:, 2], L.torso_top_m, z_head_bottom)
        self._neck_triangles = grid_triangles(len(z_rings), 20, wrap=True)
        self.meshes["neck"] = (self._neck_rest, self._neck_triangles, 0.5, np.eye(4))

        # Chair: backrest behind the torso, seat under it, armrests beside it.
        back_x = self._torso_centre[0] - hx
        z_seat = L.torso_top_m - 2.0 * hz
        w = L.chair_half_width_m
        bt = L.backrest_thickness_m
        boxes = {
            "backrest": ((back_x - bt, -w, z_seat), (back_x, w, L.torso_top_m - 0.06)),
            "seat": ((back_x - bt, -w, z_seat - 0.08), (back_x + 0.48, w, z_seat)),
        }
        z_arm = z_seat + 0.20
        boxes["armrest_left"] = ((back_x, w - 0.05, z_arm), (back_x + 0.42, w + 0.02, z_arm + 0.05))
        boxes["armrest_right"] = (
            (back_x, -w - 0.02, z_arm),
            (back_x + 0.42, -w + 0.05, z_arm + 0.05),
        )
        # Headrest pad: flat front at the head's rearmost point within its footprint (touching
        # it at rest), on a post down to the backrest.
        pt, pw, ph = L.headrest_size_m
        zc = L.headrest_z_m
        foot = (np.abs(head_vertices[:, 1]) <= 0.5 * pw) & (
            np.abs(head_vertices[:, 2] - zc) <= 0.5 * ph
        )
        x_touch = (
            float(head_vertices[foot, 0].min()) if foot.any() else float(head_vertices[:, 0].min())
        )
        self.headrest_front_x_m = x_touch
        boxes["headrest"] = (
            (x_touch - pt, -0.5 * pw, zc - 0.5 * ph),
            (x_touch, 0.5 * pw, zc + 0.5 * ph),
        )
        post_x = x_touch - pt
        boxes["headrest_post"] = (
            (min(post_x - 0.03, back_x - bt), -0.02, L.torso_top_m - 0.10),
            (post_x, 0.02, zc - 0.5 * ph + 0.01),
        )

        # Room: walls (thin boxes) and floor, big enough to fill the view.
        f = -L.floor_m
        # Cabinet: its front face's centre on a ray near the image's side border at the drawn
        # depth, so the border cuts it and its front sits at the depth band's far edge.
        cab_lo, cab_hi = boxes["cabinet"] = self._cabinet_box(T_world_cam, intrinsics, f)
        # The walls stand behind the cabinet, not through it.
        #: x of the back wall's face and y of the side wall's face (seat frame, m).
        self.back_wall_x_m = min(-L.back_wall_m, cab_lo[0] - 0.01)
        self.side_wall_y_m = -L.side_wall_m
        if cab_hi[1] < 0.0:
            self.side_wall_y_m = min(self.side_wall_y_m, cab_lo[1] - 0.01)
        bx, sy = self.back_wall_x_m, self.side_wall_y_m
        boxes["floor"] = ((-6.0, -6.0, f - 0.05), (6.0, 6.0, f))
        boxes["wall_back"] = ((bx - 0.1, -6.0, f), (bx, 6.0, f + 2.8))
        boxes["wall_side"] = ((-6.0, sy - 0.1, f), (6.0, sy, f + 2.8))
        # Door frame in the back wall: two posts and a lintel proud of it by 4 cm.
        dx = bx
        dy, dw = L.door_y_m, L.door_width_m
        boxes["door_post_left"] = (
            (dx, dy + 0.5 * dw, f),
            (dx + 0.04, dy + 0.5 * dw + 0.08, f + 2.1),
        )
        boxes["door_post_right"] = (
            (dx, dy - 0.5 * dw - 0.08, f),
            (dx + 0.04, dy - 0.5 * dw, f + 2.1),
        )
        boxes["door_lintel"] = (
            (dx, dy - 0.5 * dw - 0.08, f + 2.02),
            (dx + 0.04, dy + 0.5 * dw + 0.08, f + 2.1),
        )
        # Cart beside the patient (inside the depth band), a box on it.
        cx, cy = L.cart_xy_m
        ct = f + L.cart_height_m
        boxes["cart_top"] = ((cx - 0.2, cy - 0.15, ct - 0.03), (cx + 0.2, cy + 0.15, ct))
        boxes["cart_box"] = ((cx - 0.08, cy - 0.1, ct), (cx + 0.1, cy + 0.02, ct + 0.12))
        albedo = {"floor": 0.3, "wall_back": 0.7, "wall_side": 0.7, "cabinet": 0.5}
        for name, (lo, hi) in boxes.items():
            v, tri = box_mesh(np.array(lo), np.array(hi))
            self.meshes[name] = (v, tri, albedo.get(name, 0.4), np.eye(4))
        names = {n for group in ELEMENTS.values() for n in group}
        if set(self.meshes) != names:
            raise AssertionError(
                f"meshes {sorted(self.meshes)} differ from ELEMENTS {sorted(names)}"
            )

    def _cabinet_box(self, T_world_cam, k, floor_z):
        L = self.layout
        T_seat_cam = invert(self.T_world_seat) @ T_world_cam
        u = k.width - 15.0 if L.cabinet_side > 0 else 15.0
        v = 0.5 * k.height
        ray = np.array([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0])
        p = T_seat_cam[:3, :3] @ (ray * L.cabinet_depth_m) + T_seat_cam[:3, 3]
        d, w, h = L.cabinet_size_m
        # Front face toward the camera's side of the room (+x), its centre at p.
        lo = (p[0] - d, p[1] - 0.5 * w, floor_z)
        hi = (p[0], p[1] + 0.5 * w, max(floor_z + h, p[2] + 0.2))
        return lo, hi

    # ----- renderer ------------------------------------------------------------------------
    def add_to(self, renderer) -> None:
        """Add every mesh to ``renderer`` (a ``sim.kinect.DepthRenderer``), posed at rest."""
        for name, (v, f, albedo, T_seat_obj) in self.meshes.items():
            deformable = None
            if name == "torso":
                # One part (every vertex): the rigid back and the breathing front cast as two
                # parts over the same rectangle cost 5 ms a frame, one part ~2.5 ms.
                deformable = np.ones(len(v), dtype=bool)
            elif name == "neck":
                # Skinned in the world frame: its vertices are world points, its pose identity.
                deformable = np.ones(len(v), dtype=bool)
                v = self.neck_vertices(0.0, self.T_world_seat)
            renderer.add_mesh(
                PREFIX + name,
                v,
                f,
                albedo=albedo,
                deformable=deformable,
                static=name not in MOVING,
                primary=False,
            )
            T = np.eye(4) if name == "neck" else self.T_world_seat @ T_seat_obj
            renderer.set_pose(PREFIX + name, T)

    def T_seat_torso(self, t_s: float) -> np.ndarray:
        """The torso's frame in the seat frame at ``t_s`` (s): rest pose times its slow drift."""
        L = self.layout
        amp = np.concatenate([L.drift_m, L.drift_rad])
        phase = np.asarray(L.drift_phase_rad)
        hz = np.asarray(L.drift_hz)[:, None]
        # Two sinusoids per component, each scaled so their sum stays within the amplitude.
        d = 0.5 * amp * np.sin(2.0 * np.pi * hz * t_s + phase).sum(axis=0)
        return self.T_seat_torso0 @ _pose(_rotvec_matrix(d[3:]), d[:3])

    def breath(self, t_s: float) -> float:
        """Breathing phase in [-1, 1] at ``t_s`` (s)."""
        L = self.layout
        return float(np.sin(2.0 * np.pi * L.breath_hz * t_s + L.breath_phase_rad))

    def torso_vertices(self, t_s: float) -> np.ndarray:
        """(V, 3) torso vertices in its own frame at ``t_s``: the rest shape breathing."""
        return self._torso_rest + self.breath(t_s) * self._breath_dir

    def neck_vertices(self, t_s: float, T_world_head: np.ndarray) -> np.ndarray:
        """(V, 3) neck vertices in the world: each ring between where the torso carries it and
        where the head carries it, by its weight (linear blend skinning)."""
        T_world_torso = self.T_world_seat @ self.T_seat_torso(t_s)
        # The rest neck in the torso's and the head's frames, both from the seat frame.
        T_torso_seat = invert(self.T_seat_torso0)
        p_seat = self._neck_rest
        by_torso = p_seat @ (T_world_torso[:3, :3] @ T_torso_seat[:3, :3]).T + (
            T_world_torso[:3, :3] @ T_torso_seat[:3, 3] + T_world_torso[:3, 3]
        )
        T_world_head = check_transform(T_world_head, "T_world_head")
        by_head = p_seat @ T_world_head[:3, :3].T + T_world_head[:3, 3]
        w = self._neck_weight[:, None]
        return (1.0 - w) * by_torso + w * by_head

    def place(self, renderer, t_s: float, T_world_head: np.ndarray) -> None:
        """Pose the moving parts in ``renderer`` for time ``t_s`` (s), the head at
        ``T_world_head`` (4, 4): the torso's drift and breath, the neck between torso and head."""
        renderer.set_pose(PREFIX + "torso", self.T_world_seat @ self.T_seat_torso(t_s))
        renderer.set_vertices(PREFIX + "torso", self.torso_vertices(t_s))
        renderer.set_vertices(PREFIX + "neck", self.neck_vertices(t_s, T_world_head))

    def masks(self, object_ids: np.ndarray, names: list[str]) -> dict[str, np.ndarray]:
        """Per-element (H, W) bool masks from a frame's ``object_ids`` and the renderer's
        ``names`` (the pixels whose nearest surface is that element)."""
        out = {}
        for element, parts in ELEMENTS.items():
            idx = [names.index(PREFIX + p) for p in parts]
            out[element] = np.isin(object_ids, idx)
        return out
