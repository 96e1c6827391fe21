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

Layout. ``clinic_layout(seed)`` draws every dimension: the back wall 0.35-1.3 m behind the
head, a side wall, the floor, a door frame in the back wall, a cabinet whose front face is
1.5-1.7 m from the camera (the far edge of the head tracker's depth band) and which the image
border cuts, a cart beside the patient inside the band, the torso's size and lean, the
chair's, the breathing and drift. The walls stand behind the cabinet (pushed back if needed).
With the default camera and head pose, over seeds 0-199: walls 1.1-3.2 m from the camera, the
cabinet cut by the border in every one, not one head pixel hidden by the scene (head at rest).

``render_clinic_frame`` renders one seeded frame (head + clinic, no arm) for other modules'
tests and benches; ``ClinicRig`` renders a sequence from one renderer (the sensor's noise keeps
its time correlation); ``sim.world.SimWorld(scene="clinic")`` adds the scene to the full rig.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tmsbot.schemas.geometry import check_transform, invert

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


@dataclass(frozen=True)
class ClinicLayout:
    """Every seeded dimension of the clinic; lengths in metres in the seat frame S (head frame
    at rest), angles in radians, frequencies in hertz.

    Attributes
    ----------
    torso_half_m : (3,) float
        Torso semi-axes: half depth (x), half shoulder width (y), half height (z).
    torso_top_m : float
        z of the shoulders' top (below the head centre, so negative).
    chest_front_m : float
        x of the chest's front at rest.
    torso_lean_rad : float
        Backward lean of the torso about S's y axis (positive: top toward -x).
    breath_hz, breath_phase_rad : float
        Breathing frequency and phase.
    breath_chest_m, breath_shoulder_m : float
        Breathing amplitude of the chest (forward) and of the shoulders (up).
    drift_m : (3,) float, drift_rad : (3,) float
        Amplitudes of the torso's slow drift (translation, rotation vector).
    drift_hz : (2,) float, drift_phase_rad : (2, 6) float
        The drift's two frequencies and each component's phases.
    neck_radii_m : (2,) float
        Neck half depth (x) and half width (y).
    chair_half_width_m, backrest_thickness_m : float
        The backrest's half width and thickness.
    headrest_size_m : (3,) float
        Headrest pad thickness (x), width (y), height (z).
    headrest_z_m : float
        Height of the pad's centre (S z).
    back_wall_m : float
        Back wall at x = -back_wall_m.
    side_wall_m : float
        Side wall (patient's right) at y = -side_wall_m.
    floor_m : float
        Floor at z = -floor_m.
    door_y_m, door_width_m : float
        Door centre along the back wall (y) and clear width.
    cabinet_depth_m : float
        Camera depth (m) of the cabinet's front face centre.
    cabinet_side : int
        +1: the cabinet is cut by the image's right border, -1: the left.
    cabinet_size_m : (3,) float
        Cabinet depth, width, height above the floor.
    cart_xy_m : (2,) float
        Cart centre (x, y) beside the patient.
    cart_height_m : float
        Height of the cart top above the floor.
    """

    torso_half_m: tuple[float, float, float]
    torso_top_m: float
    chest_front_m: float
    torso_lean_rad: float
    breath_hz: float
    breath_phase_rad: float
    breath_chest_m: float
    breath_shoulder_m: float
    drift_m: tuple[float, float, float]
    drift_rad: tuple[float, float, float]
    drift_hz: tuple[float, float]
    drift_phase_rad: tuple[tuple[float, ...], tuple[float, ...]]
    neck_radii_m: tuple[float, float]
    chair_half_width_m: float
    backrest_thickness_m: float
    headrest_size_m: tuple[float, float, float]
    headrest_z_m: float
    back_wall_m: float
    side_wall_m: float
    floor_m: float
    door_y_m: float
    door_width_m: float
    cabinet_depth_m: float
    cabinet_side: int
    cabinet_size_m: tuple[float, float, float]
    cart_xy_m: tuple[float, float]
    cart_height_m: float


def clinic_layout(seed: int = 0) -> ClinicLayout:
    """The clinic's dimensions drawn from ``seed`` (any int; the same seed, the same room)."""
    rng = np.random.default_rng([int(seed), 0xC11])
    u = rng.uniform

    def t(*pairs):
        return tuple(float(u(lo, hi)) for lo, hi in pairs)

    half = t((0.10, 0.13), (0.19, 0.23), (0.30, 0.36))
    return ClinicLayout(
        torso_half_m=half,
        torso_top_m=float(u(-0.215, -0.185)),
        chest_front_m=float(u(0.055, 0.085)),
        torso_lean_rad=float(np.radians(u(-3.0, 8.0))),
        breath_hz=float(u(0.2, 0.3)),
        breath_phase_rad=float(u(0.0, 2.0 * np.pi)),
        breath_chest_m=float(u(0.0015, 0.003)),
        breath_shoulder_m=float(u(0.0008, 0.002)),
        drift_m=t((0.001, 0.003), (0.001, 0.003), (0.0005, 0.0015)),
        drift_rad=tuple(np.radians(t((0.1, 0.4), (0.1, 0.4), (0.2, 0.6))).tolist()),
        drift_hz=t((1 / 60.0, 1 / 30.0), (1 / 25.0, 1 / 15.0)),
        drift_phase_rad=(
            tuple(rng.uniform(0.0, 2.0 * np.pi, 6).tolist()),
            tuple(rng.uniform(0.0, 2.0 * np.pi, 6).tolist()),
        ),
        neck_radii_m=t((0.048, 0.056), (0.043, 0.050)),
        chair_half_width_m=float(half[1] + u(0.03, 0.07)),
        backrest_thickness_m=float(u(0.05, 0.08)),
        headrest_size_m=t((0.05, 0.07), (0.20, 0.28), (0.11, 0.15)),
        headrest_z_m=float(u(-0.02, 0.03)),
        back_wall_m=float(u(0.35, 1.3)),
        side_wall_m=float(u(0.8, 1.8)),
        floor_m=float(u(1.1, 1.25)),
        door_y_m=float(u(-0.9, 0.9)),
        door_width_m=float(u(0.8, 1.0)),
        cabinet_depth_m=float(u(1.5, 1.7)),
        cabinet_side=int(rng.choice([-1, 1])),
        cabinet_size_m=t((0.4, 0.6), (0.5, 0.9), (0.9, 1.9)),
        cart_xy_m=t((-0.25, 0.15), (-0.75, -0.5)),
        cart_height_m=float(u(0.75, 0.95)),
    )


# ----- meshes ------------------------------------------------------------------------------
def box_mesh(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box from corner ``lo`` to ``hi`` (3,) m: (8, 3) vertices, (12, 3)
    triangles, counter-clockwise seen from outside."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if np.any(hi <= lo):
        raise ValueError(f"box needs hi > lo on every axis, got {lo} and {hi}")
    v = np.array([[(hi if i >> k & 1 else lo)[k] for k in range(3)] for i in range(8)])
    f = np.array(
        [
            [0, 2, 1], [1, 2, 3],  # -z
            [4, 5, 6], [5, 7, 6],  # +z
            [0, 1, 4], [1, 5, 4],  # -y
            [2, 6, 3], [3, 6, 7],  # +y
            [0, 4, 2], [2, 4, 6],  # -x
            [1, 3, 5], [3, 7, 5],  # +x
        ]
    )  # fmt: skip
    return v, f


def _grid_triangles(rows: int, cols: int, wrap: bool) -> np.ndarray:
    """Triangles of a (rows, cols) vertex grid, rows along a tube, columns around it."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    a = r * cols + c
    b = r * cols + (c + 1) % cols
    return np.concatenate(
        [np.stack([a, b, a + cols], -1), np.stack([b, b + cols, a + cols], -1)]
    ).reshape(-1, 3)


def _spow(x: np.ndarray, e: float) -> np.ndarray:
    return np.sign(x) * np.abs(x) ** e


def torso_mesh(
    half_m: tuple[float, float, float],
    shoulder_drop_m: float = 0.05,
    n_lat: int = 28,
    n_lon: int = 48,
) -> tuple[np.ndarray, np.ndarray]:
    """A boxy superellipsoid torso centred at the origin (semi-axes ``half_m`` (x, y, z) m),
    its top sloping down by ``shoulder_drop_m`` from the neck to the shoulders' ends. Returns
    (V, 3) vertices and (F, 3) triangles."""
    lat = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_lat)
    lon = np.linspace(-np.pi, np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    e_v, e_h = 0.35, 0.6  # < 1: boxy; the vertical exponent makes the shoulders square-ish
    cl = _spow(np.cos(la), e_v)
    x = half_m[0] * cl * _spow(np.cos(lo), e_h)
    y = half_m[1] * cl * _spow(np.sin(lo), e_h)
    z = half_m[2] * _spow(np.sin(la), e_v)
    # Sloping shoulders: the upper part drops toward the sides, most at the top.
    z = z - shoulder_drop_m * (y / half_m[1]) ** 2 * _smoothstep(z / half_m[2], 0.0, 1.0)
    v = np.stack([x, y, z], -1).reshape(-1, 3)
    f = _grid_triangles(n_lat, n_lon, wrap=True)
    # The poles' rows collapse to points: degenerate triangles are harmless to ray casting.
    return v, f


def _tube_rest(
    centre_xy: np.ndarray, radii: tuple[float, float], z_m: np.ndarray, n_around: int = 20
) -> np.ndarray:
    """(len(z_m) * n_around, 3) rest vertices of an elliptic tube, rings along z."""
    a = np.linspace(0.0, 2.0 * np.pi, n_around, endpoint=False)
    ring = np.stack([radii[0] * np.cos(a), radii[1] * np.sin(a)], -1) + centre_xy
    v = np.empty((len(z_m), n_around, 3))
    v[..., :2] = ring
    v[..., 2] = np.asarray(z_m)[:, None]
    return v.reshape(-1, 3)


def _smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    s = np.clip((np.asarray(x) - lo) / (hi - lo), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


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
        front = _smoothstep(tv[:, 0] / hx, 0.0, 0.8) * _smoothstep(tv[:, 2] / hz, -0.6, 0.3)
        top = _smoothstep(tv[:, 2] / hz, 0.4, 0.95)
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
        self._neck_rest = _tube_rest(np.array([-0.015, 0.0]), L.neck_radii_m, z_rings)
        self._neck_weight = _smoothstep(self._neck_rest[:, 2], L.torso_top_m, z_head_bottom)
        self._neck_triangles = _grid_triangles(len(z_rings), 20, wrap=True)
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


# ----- one-shot frames for tests and benches ------------------------------------------------
class ClinicFrame(NamedTuple):
    """One rendered clinic frame.

    Attributes
    ----------
    depth_mm : (H, W) uint16
        Measured depth (mm), 0 = no return.
    intrinsics : sim.kinect.Intrinsics
        The camera's pinhole model (OpenCV convention).
    T_cam_head : (4, 4) float
        True head pose in the camera frame (the skull's).
    masks : dict[str, (H, W) bool]
        Pixels whose nearest surface is each element: ``head`` and every key of ``ELEMENTS``
        (torso, neck, chair, headrest, wall, floor, door, cabinet, cart). A masked pixel may
        still read 0 (a dropout, an edge, out of range).
    """

    depth_mm: np.ndarray
    intrinsics: object
    T_cam_head: np.ndarray
    masks: dict[str, np.ndarray]


class ClinicRig:
    """A head in the clinic seen by a Kinect, without the arm: one renderer for a sequence.

    Parameters
    ----------
    seed : int
        Layout seed (``clinic_layout``); the sensor noise is seeded by ``noise_seed``.
    head : HeadShape, str or None
        None: ``head_model``'s default head; a ``head_library`` name (varied by ``head_seed``);
        or a ``HeadShape``.
    noise : str, SensorProfile or KinectNoise
        The sensor model (a ``sim.kinect_noise`` profile name: ideal, nominal, harsh).
    T_world_head0, T_world_cam : (4, 4), optional
        The seat (head at rest) and the camera; defaults ``sim.world``'s layout.
    intrinsics : sim.kinect.Intrinsics
        Default the Kinect v2's.
    noise_seed : int, optional
        Default ``seed``.
    head_seed : int
        Variation of a library head.
    deformable : bool
        The head's jaw and cheeks may move (``renderer.set_vertices("head", ...)`` with a
        library head's ``face_vertices``); a library head only.
    """

    def __init__(
        self,
        seed: int = 0,
        head=None,
        noise="nominal",
        T_world_head0: np.ndarray | None = None,
        T_world_cam: np.ndarray | None = None,
        intrinsics=None,
        noise_seed: int | None = None,
        head_seed: int = 0,
        deformable: bool = False,
    ) -> None:
        from tmsbot.sim.head_library import head_shape
        from tmsbot.sim.head_model import head_mesh
        from tmsbot.sim.kinect import KINECT_V2, DepthRenderer
        from tmsbot.sim.world import T_BASE_CAM, T_BASE_HEAD0

        self.intrinsics = KINECT_V2 if intrinsics is None else intrinsics
        self.T_world_head0 = check_transform(
            T_BASE_HEAD0 if T_world_head0 is None else T_world_head0, "T_world_head0"
        )
        self.T_world_cam = check_transform(
            T_BASE_CAM if T_world_cam is None else T_world_cam, "T_world_cam"
        )
        if isinstance(head, str):
            head = head_shape(head, seed=head_seed)
        if deformable and head is None:
            raise ValueError("deformable needs a library head (a HeadShape or its name)")
        if head is None:
            v, f = head_mesh()
            absorbing = None
        else:
            v, f, absorbing = head.vertices, head.triangles, head.ir_absorbing
        self.head_vertices, self.head_triangles = v, f
        self.renderer = DepthRenderer(
            self.intrinsics, noise, seed=int(seed if noise_seed is None else noise_seed)
        )
        self.renderer.add_mesh(
            "head", v, f, albedo=0.6, ir_absorbing=absorbing,
            deformable=head.deformable if deformable else None,
        )  # fmt: skip
        self.scene = ClinicScene(
            clinic_layout(seed), v, self.T_world_head0, self.T_world_cam, self.intrinsics
        )
        self.scene.add_to(self.renderer)

    def frame(self, t_s: float = 0.0, T_world_head: np.ndarray | None = None) -> ClinicFrame:
        """Render the frame at ``t_s`` (s) with the head at ``T_world_head`` (default at rest);
        successive calls are successive sensor frames."""
        T_world_head = check_transform(
            self.T_world_head0 if T_world_head is None else T_world_head, "T_world_head"
        )
        r = self.renderer
        r.set_pose("head", T_world_head)
        self.scene.place(r, float(t_s), T_world_head)
        f = r.render(self.T_world_cam, with_truth=True, with_ir=False)
        masks = {"head": f.object_ids == r.names.index("head")}
        masks |= self.scene.masks(f.object_ids, r.names)
        return ClinicFrame(
            f.depth_mm, self.intrinsics, invert(self.T_world_cam) @ T_world_head, masks
        )


def render_clinic_frame(
    seed: int,
    head=None,
    noise="nominal",
    T_world_head: np.ndarray | None = None,
    t_s: float = 0.0,
    **rig_kw,
) -> ClinicFrame:
    """Render one seeded clinic frame: a head in the chair of ``clinic_layout(seed)``, seen by
    the default camera (no arm, no coil).

    Parameters
    ----------
    seed : int
        Layout and noise seed: the same seed, the same frame.
    head : HeadShape, str or None
        None for ``head_model``'s default head, a ``head_library`` name, or a ``HeadShape``.
    noise : str, SensorProfile or KinectNoise
        Sensor model; ``"nominal"`` by default (``"ideal"``, ``"harsh"``).
    T_world_head : (4, 4), optional
        The head in the world (robot base) frame; default at rest, ``sim.world.T_BASE_HEAD0``.
        The scene is laid out around the rest pose, so a moved head moves against it.
    t_s : float
        Scene time (s): the torso's breathing and drift.
    **rig_kw :
        ``ClinicRig``'s other parameters (``T_world_head0``, ``T_world_cam``, ``intrinsics``,
        ``noise_seed``, ``head_seed``).

    Returns
    -------
    ClinicFrame
        ``(depth_mm (H, W) uint16, intrinsics, T_cam_head (4, 4), masks)``.
    """
    return ClinicRig(seed, head, noise, **rig_kw).frame(t_s, T_world_head)
