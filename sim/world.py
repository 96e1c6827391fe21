"""The simulated rig: a UR arm holding a coil (or a checkerboard), a moving head and a Kinect,
with ground truth for every frame.

World frame = robot base frame B (the UR controller's DH base; see ``sim.robot``), z up.
Default layout (all overridable): the head centre sits 0.5 m in front of the base along +x,
0.25 m above it, facing +y with its left side (C3) toward the robot; the camera stands 1.15 m
from the head, in front of the face, to the robot's side and above, looking at the head centre.
``Q_HOME`` holds the coil 50 mm above C3 (elbow up, wrist clear of its singularity).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tmsbot.robot.coil import coil_face_points, coil_mesh
from tmsbot.schemas.geometry import invert, look_at, rotation_angle_rad
from tmsbot.sim.distance_field import SurfaceDistance, head_distance
from tmsbot.sim.head_library import HeadShape, head_shape
from tmsbot.sim.head_model import head_mesh, scalp_target
from tmsbot.sim.kinect import (
    KINECT_V2,
    DepthRenderer,
    Frame,
    Intrinsics,
    KinectNoise,
    SensorProfile,
    check_transform,
)
from tmsbot.sim.motion import Profile, Still
from tmsbot.sim.robot import SimRobot, resolved_urdf_text

#: Head centre pose in B: 0.5 m along +x, 0.25 m up, face toward +y, left ear toward -x.
T_BASE_HEAD0 = np.array(
    [[0.0, -1.0, 0.0, 0.50], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.25], [0.0, 0.0, 0.0, 1.0]]
)
#: Coil frame in the flange (tool0) frame: coil z along the tool axis, its contact face 75 mm
#: out from the flange (a 60 mm mount plus the 15 mm coil body).
T_FLANGE_COIL = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.075], [0.0, 0.0, 0.0, 1.0]]
)
#: Checkerboard frame in the flange frame: printed face along the tool axis, 10 mm out, and
#: rotated 90 deg about z so its long side is not parallel to any obvious robot axis.
T_FLANGE_MARKER = np.array(
    [[0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.010], [0.0, 0.0, 0.0, 1.0]]
)
#: Default board: 8 x 6 squares of 30 mm (7 x 5 inner corners), 15 mm white margin.
BOARD = (8, 6, 0.030, 0.015)
#: UR5 joint angles (rad) holding the coil 50 mm above C3 at the default head pose.
Q_HOME = np.array([2.685, -1.889, 1.887, 0.443, 1.160, -0.189])


#: Camera 1.15 m from the head centre, in front of the face, toward the robot and above.
T_BASE_CAM = look_at(
    T_BASE_HEAD0[:3, 3] + 1.15 * np.array([-0.25, 1.0, 0.45]) / np.linalg.norm([-0.25, 1.0, 0.45]),
    T_BASE_HEAD0[:3, 3],
)


@dataclass(frozen=True)
class Contact:
    """Coil-versus-head proximity.

    Attributes
    ----------
    contact : bool
        True when any coil sample point is inside the head surface.
    clearance_mm : float
        Smallest signed distance of the coil samples to the head surface (mm); negative is
        the penetration depth.
    """

    contact: bool
    clearance_mm: float


def _link_collision_meshes(model: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Collision meshes of the URDF's links in their link frames: name -> (V, F)."""
    import open3d as o3d
    from scipy.spatial.transform import Rotation

    root = ET.fromstring(resolved_urdf_text(model))
    meshes = {}
    for link in root.iter("link"):
        mesh = link.find("collision/geometry/mesh")
        if mesh is None:
            continue
        m = o3d.io.read_triangle_mesh(str(Path(mesh.get("filename"))))
        v = np.asarray(m.vertices, dtype=np.float64)
        if mesh.get("scale"):
            v = v * np.array([float(s) for s in mesh.get("scale").split()])
        origin = link.find("collision/origin")
        if origin is not None:
            xyz = [float(s) for s in origin.get("xyz", "0 0 0").split()]
            rpy = [float(s) for s in origin.get("rpy", "0 0 0").split()]
            v = v @ Rotation.from_euler("xyz", rpy).as_matrix().T + xyz
        meshes[link.get("name")] = (v, np.asarray(m.triangles, dtype=np.int32))
    return meshes


def view_box(k: Intrinsics, centre_cam: np.ndarray, radius_m: float) -> tuple[int, int, int, int]:
    """Pixel rectangle (u0, u1, v0, v1), exclusive ends, of a disc of ``radius_m`` (m) facing
    the camera at ``centre_cam`` (3,) (m, camera frame), cut to the image of ``k``: what lies
    beside the head at its depth. (0, 0, 0, 0) when the disc is out of the image."""
    z = max(float(centre_cam[2]), 0.1)
    u, v = k.fx * centre_cam[0] / z + k.cx, k.fy * centre_cam[1] / z + k.cy
    hu, hv = k.fx * radius_m / z, k.fy * radius_m / z
    u0, u1 = max(int(np.floor(u - hu)), 0), min(int(np.ceil(u + hu)) + 1, k.width)
    v0, v1 = max(int(np.floor(v - hv)), 0), min(int(np.ceil(v + hv)) + 1, k.height)
    return (u0, u1, v0, v1) if u0 < u1 and v0 < v1 else (0, 0, 0, 0)


def _inside(a, b) -> bool:
    """Pixel rectangle ``a`` (u0, u1, v0, v1) lies within ``b``."""
    return b[0] <= a[0] and a[1] <= b[1] and b[2] <= a[2] and a[3] <= b[3]


class SimWorld:
    """Robot + head + camera, stepped in time, with rendering and ground truth.

    Parameters
    ----------
    model : str
        UR model for ``SimRobot``.
    tool : str
        ``"coil"`` (figure-of-eight coil on the flange), ``"board"`` (checkerboard on the
        flange) or ``"none"``.
    profile : Profile, optional
        Head motion; default ``Still()``.
    T_base_head0, T_base_cam, T_flange_coil, T_flange_marker : (4, 4), optional
        Layout; defaults are the module constants.
    T_head_target : (4, 4), optional
        Coil target on the scalp (default ``scalp_target("c3")``).
    board : (cols, rows, square_m, margin_m)
        Checkerboard geometry for ``tool="board"``.
    render_robot : bool
        Ray-cast the arm's collision meshes too (occlusion by the arm, as a real camera sees).
    intrinsics, noise, seed, nthreads :
        Passed to ``DepthRenderer`` (``noise``: ``KinectNoise``, a ``SensorProfile`` or a
        profile name).
    head : HeadShape or str, optional
        The head: None for ``head_model.head_mesh()`` (the default), a ``head_library`` name
        (varied by ``head_seed``) or a ``HeadShape`` (e.g. from ``load_head_mesh``). Its
        IR-absorbing triangles (hair) go to the renderer; the default target is its C3.
    face_motion : str
        Non-rigid face motion (``head_library.FACE_MOTIONS``) played on the head's jaw and
        cheeks at world time; the truth head pose stays the skull's.
    scene : str
        What surrounds the head: ``"empty"`` (nothing) or ``"clinic"`` (``sim.clinic``: a
        seated torso that breathes, a neck, a chair with a headrest, walls, a door frame, a
        cabinet, a cart), laid out by ``scene_seed`` around ``T_base_seat``.
    scene_seed : int
        The clinic's layout seed (``sim.clinic_layout.clinic_layout``).
    view_margin_m : float, optional
        In the clinic, cast and measure only the pixels within this margin of the head's
        bounding sphere (around the seat; moved with the head when the head nears its edge):
        the head, the headrest and chair, the shoulders and the wall behind; the rest of the
        image from ``view_fill_frames`` whole frames (``sim.kinect.DepthRenderer.render``).
        None: every frame whole (~17 ms of CPU a frame on this machine). Not while the board
        is on (the calibration sees all of it).
    view_fill_frames : int
        With a view: outside it, the depth of one of this many whole frames rendered from the
        camera's pose, drawn at random each frame, so the frame still shows the room; 0 leaves
        it 0.
    hair : bool
        The camera sees hair over a library or mesh head (``sim.hair.hair_mesh``, seeded by
        ``seed``); the head's truth, contact and distance stay the scalp's.
    T_base_seat : (4, 4), optional
        Where the patient sits: the head at rest the clinic is laid out around (default
        ``T_base_head0``; a rebuilt world passes the first world's, so the room stays put).
    q0 : (6,), optional
        Initial joints (default ``Q_HOME``).
    **robot_kw :
        Passed to ``SimRobot`` (``control_period_s``, ``delay_cycles``, limits ...).
    """

    def __init__(
        self,
        model: str = "ur5",
        tool: str = "coil",
        profile: Profile | None = None,
        T_base_head0: np.ndarray | None = None,
        T_base_cam: np.ndarray | None = None,
        T_flange_coil: np.ndarray | None = None,
        T_flange_marker: np.ndarray | None = None,
        T_head_target: np.ndarray | None = None,
        board: tuple[int, int, float, float] = BOARD,
        render_robot: bool = True,
        intrinsics: Intrinsics = KINECT_V2,
        noise: KinectNoise | SensorProfile | str | None = None,
        seed: int = 0,
        nthreads: int = 1,
        q0: np.ndarray | None = None,
        head: HeadShape | str | None = None,
        head_seed: int = 0,
        face_motion: str = "none",
        scene: str = "empty",
        scene_seed: int = 0,
        T_base_seat: np.ndarray | None = None,
        view_margin_m: float | None = None,
        view_fill_frames: int = 8,
        hair: bool = False,
        **robot_kw,
    ) -> None:
        from tmsbot.sim.clinic import check_scene

        if tool not in ("coil", "board", "none"):
            raise ValueError(f"tool must be 'coil', 'board' or 'none', got {tool!r}")
        self.tool = tool
        self.scene = check_scene(scene)
        self.profile = Still() if profile is None else profile
        self.T_base_head0 = check_transform(
            T_BASE_HEAD0 if T_base_head0 is None else T_base_head0, "T_base_head0"
        )
        self.T_base_cam = check_transform(
            T_BASE_CAM if T_base_cam is None else T_base_cam, "T_base_cam"
        )
        self.T_flange_coil = check_transform(
            T_FLANGE_COIL if T_flange_coil is None else T_flange_coil, "T_flange_coil"
        )
        self.T_flange_marker = check_transform(
            T_FLANGE_MARKER if T_flange_marker is None else T_flange_marker, "T_flange_marker"
        )
        if isinstance(head, str):
            head = head_shape(head, seed=head_seed)
        #: The head's shape, or None for the default head.
        self.head = head
        self.face_motion = str(face_motion)
        if self.face_motion != "none" and head is None:
            self.head = head = head_shape("average")  # the default geometry, with a jaw
        if head is not None:
            head.face_state(self.face_motion, 0.0)  # rejects an unknown motion here
        default_target = scalp_target("c3") if head is None else head.scalp_target("c3")
        self.T_head_target = check_transform(
            default_target if T_head_target is None else T_head_target, "T_head_target"
        )
        self.board = board
        self.robot = SimRobot(model, q0=Q_HOME if q0 is None else q0, **robot_kw)
        self.renderer = DepthRenderer(intrinsics, noise=noise, seed=seed, nthreads=nthreads)
        if head is None:
            self.head_vertices, self.head_triangles = head_mesh()
            self.renderer.add_mesh("head", self.head_vertices, self.head_triangles, albedo=0.6)
        else:
            self.head_vertices, self.head_triangles = head.vertices, head.triangles
            moving = head.deformable if self.face_motion != "none" else None
            seen, absorbing = head.vertices, head.ir_absorbing
            if hair:
                # The camera sees the hair; the truth, the contact and the clinic the scalp.
                if moving is not None:
                    raise ValueError("hair with face motion is not supported")
                from tmsbot.sim.hair import hair_mesh

                seen, _, absorbing = hair_mesh(head, np.random.default_rng([seed, 7]))
            self.renderer.add_mesh(
                "head",
                seen,
                head.triangles,
                albedo=0.6,
                ir_absorbing=absorbing,
                deformable=moving,
            )
        if tool == "coil":
            self.renderer.add_mesh("coil", *coil_mesh(), albedo=0.3)
        elif tool == "board":
            self.renderer.add_plane_board("board", *board)
        #: The clinic around the head (``sim.clinic.ClinicScene``), or None in the empty scene.
        self.clinic = None
        self.T_base_seat = check_transform(
            self.T_base_head0 if T_base_seat is None else T_base_seat, "T_base_seat"
        )
        if self.scene == "clinic":
            from tmsbot.sim.clinic import ClinicScene
            from tmsbot.sim.clinic_layout import clinic_layout

            self.clinic = ClinicScene(
                clinic_layout(scene_seed),
                self.head_vertices,
                self.T_base_seat,
                self.T_base_cam,
                intrinsics,
            )
            self.clinic.add_to(self.renderer)
        if view_margin_m is not None and not view_margin_m >= 0.0:
            raise ValueError(f"view_margin_m must be >= 0 or None, got {view_margin_m}")
        #: Margin of the clinic's view around the head (m), None for the whole image (and
        #: while the board is on: the calibration needs all of it).
        self.view_margin_m = None if self.clinic is None or tool == "board" else view_margin_m
        if self.view_margin_m is not None:
            self.renderer.outside_clip_frames = view_fill_frames
        self._head_radius_m = float(np.linalg.norm(self.head_vertices, axis=1).max())
        self._link_names: list[str] = []
        if render_robot:
            for name, (v, f) in _link_collision_meshes(model).items():
                self.renderer.add_mesh(f"link:{name}", v, f, albedo=0.4, occluder_only=True)
                self._link_names.append(name)
        #: Signed distance to the head surface, head frame (m); shared by worlds in a process.
        if head is None:
            self._head_distance = head_distance()
        else:
            # Kept on the shape: a tool swap rebuilds the world and must not wait ~1 s again.
            if getattr(head, "_surface_distance", None) is None:
                head._surface_distance = SurfaceDistance(head.vertices, head.triangles)
            self._head_distance = head._surface_distance
        self._coil_points = coil_face_points()
        self.t_s = 0.0
        self.T_base_head = self.T_base_head_at(0.0)

    # ----- time ----------------------------------------------------------------------------
    def step(self, t_s: float) -> None:
        """Advance to time ``t_s`` (s): robot control periods up to ``t_s``, head at ``t_s``."""
        if t_s < self.t_s:
            raise ValueError(f"time must not go backwards: {t_s} < {self.t_s}")
        dt = self.robot.dt
        while (self.robot.steps + 1) * dt <= t_s + 1e-12:
            self.robot.step()
        self.t_s = float(t_s)
        self.T_base_head = self.T_base_head_at(self.t_s)

    def T_base_head_at(self, t_s: float) -> np.ndarray:
        """The head in the base frame (4, 4) at time ``t_s`` (s) of its motion profile."""
        return self.T_base_head0 @ self.profile.pose(t_s)

    # ----- sensing -------------------------------------------------------------------------
    def render(self, with_truth: bool = True) -> Frame:
        """Depth/IR frame of the current scene from ``T_base_cam``."""
        self.place_objects()
        return self.renderer.render(self.T_base_cam, with_truth=with_truth)

    def place_objects(self) -> None:
        """Copy the current head, tool and link poses into the renderer.

        After this, ``renderer.render(T_base_cam)`` touches neither PyBullet nor the world, so
        it may run on another thread while the arm's control loop goes on.
        """
        r = self.renderer
        r.set_pose("head", self.T_base_head)
        if self.clinic is not None:
            self.clinic.place(r, self.t_s, self.T_base_head)
            if self.view_margin_m is not None:
                r.clip = self._view_clip(r.clip)
        if self.face_motion != "none":
            r.set_vertices("head", self.head.face_vertices(self.face_motion, self.t_s))
        T_base_flange = self.robot.T_base_tool0()
        if self.tool == "coil":
            r.set_pose("coil", T_base_flange @ self.T_flange_coil)
        elif self.tool == "board":
            r.set_pose("board", T_base_flange @ self.T_flange_marker)
        if self._link_names:
            poses = self.robot.link_poses()
            for name in self._link_names:
                r.set_pose(f"link:{name}", poses[name])

    def _view_clip(self, clip):
        """The clinic's view rectangle: ``clip`` kept while the head (its sphere plus 0.1 m)
        stays inside it, else the head's sphere plus ``view_margin_m`` around the seat, or
        around the head itself when the head has left that. A rectangle that stays put keeps
        the sensor model's cached terms valid (kinect_noise: recomputed only where the scene
        changed)."""
        T_cam_base = invert(self.T_base_cam)
        centre = (T_cam_base @ self.T_base_head)[:3, 3]
        near = self._view_box(centre, self._head_radius_m + 0.1)
        if clip is not None and _inside(near, clip):
            return clip
        radius = self._head_radius_m + self.view_margin_m
        seat = self._view_box((T_cam_base @ self.T_base_seat)[:3, 3], radius)
        return seat if _inside(near, seat) else self._view_box(centre, radius)

    def _view_box(self, centre_cam: np.ndarray, radius_m: float) -> tuple[int, int, int, int]:
        return view_box(self.renderer.intrinsics, centre_cam, radius_m)

    def contact(self) -> Contact:
        """Coil-versus-head clearance from signed distances of coil face/rim points."""

        T_head_coil = invert(self.T_base_head) @ self.robot.T_base_tool0() @ self.T_flange_coil
        p = self._coil_points @ T_head_coil[:3, :3].T + T_head_coil[:3, 3]
        sd = self._head_distance(p)
        clearance = float(sd.min())
        return Contact(contact=clearance < 0.0, clearance_mm=1000.0 * clearance)

    #: The compliant scalp (``sim.scalp.ScalpContact``) after :meth:`enable_scalp`; None: the
    #: head is rigid and a contact is only reported.
    scalp = None

    def enable_scalp(self, model) -> None:
        """Make the scalp compliant (``model``: a ``sim.scalp.ScalpModel``): the coil may press
        into it and :meth:`contact_wrench` says with what force."""
        from tmsbot.sim.scalp import ScalpContact

        self.scalp = ScalpContact(model, self._head_distance, self._coil_points)

    def contact_wrench(self):
        """The scalp's wrench on the coil now (``sim.scalp.ContactWrench``), or None without a
        coil on the flange or a compliant scalp."""
        if self.scalp is None or self.tool != "coil":
            return None
        T_base_flange = self.robot.T_base_tool0()
        # The arm steps in whole control periods, the head is posed at t_s: the contact is
        # taken with both at the arm's last period (as a UR's controller reads its sensor on
        # its tick). At t_s the head ran up to a period ahead of the arm, a depth error that
        # changed from call to call, and a damping-rate spike when a call fell between periods
        # (sudden_turns, an ideal feed-forward arm, calls jittered as on a loaded machine: up
        # to 0.30 N from one call to the next, 0.05 N with both at the arm's period).
        t_arm_s = min(self.t_s, self.robot.steps * self.robot.dt)
        return self.scalp.wrench(
            self.T_base_head_at(t_arm_s), T_base_flange, self.T_flange_coil, t_arm_s
        )

    def truth(self) -> dict:
        """Ground truth now: transforms (4, 4) and the coil-to-target error.

        Keys: ``t_s``, ``T_base_head``, ``T_base_cam``, ``T_base_flange``, ``T_base_coil``,
        ``T_cam_head``, ``T_base_target``, ``T_target_coil``, ``coil_error_mm`` (distance
        between coil origin and target origin), ``coil_error_deg`` (rotation angle between coil
        and target frames), ``coil_axis_error_deg`` (angle between the z axes only), ``q``,
        ``qd``, ``protective_stop``, ``contact``, ``clearance_mm``.
        """
        T_base_flange = self.robot.T_base_tool0()
        T_base_coil = T_base_flange @ self.T_flange_coil
        T_base_target = self.T_base_head @ self.T_head_target
        T_target_coil = invert(T_base_target) @ T_base_coil
        c = self.contact()
        stop = self.robot.protective_stop
        return {
            "t_s": self.t_s,
            "T_base_head": self.T_base_head.copy(),
            "T_base_cam": self.T_base_cam.copy(),
            "T_base_flange": T_base_flange,
            "T_base_coil": T_base_coil,
            "T_cam_head": invert(self.T_base_cam) @ self.T_base_head,
            "T_base_target": T_base_target,
            "T_target_coil": T_target_coil,
            "coil_error_mm": 1000.0 * float(np.linalg.norm(T_target_coil[:3, 3])),
            "coil_error_deg": float(np.degrees(rotation_angle_rad(T_target_coil[:3, :3]))),
            "coil_axis_error_deg": float(
                np.degrees(np.arccos(np.clip(T_target_coil[2, 2], -1.0, 1.0)))
            ),
            "q": self.robot.q(),
            "qd": self.robot.qd(),
            "protective_stop": None if stop is None else stop.reason,
            "contact": c.contact,
            "clearance_mm": c.clearance_mm,
        }

    def close(self) -> None:
        """Release the PyBullet client."""
        self.robot.close()

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
