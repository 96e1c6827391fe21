"""Simulated touch sessions for the robot-to-robot calibration: what a lab logs when the coil
robot's pointer touches the points marked on the phantom head at several phantom poses.

The phantom's joints come from its closed-form IK for each pose (its truth is then the URDF's
FK of those joints, as in the world); the coil robot's joints are its IK for the pointer tip on
the mark, the pointer along the surface normal, plus what a touch adds: the tip lands
``touch_mm`` (1-sigma, per axis) off the mark (0.1 mm: a stylus seated in a conical divot
drilled at the mark). Joint encoders add ``joint_noise_rad``. Reachability is the IK's only:
the pointer's path around the head is not checked for collisions.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tmsbot import robot as kin
from tmsbot.schemas.geometry import make_transform
from tmsbot.sim.phantom import PHANTOM_BASES, T_FLANGE_HEAD, flange_goal, home_joints
from tmsbot.sim.world import Q_HOME, T_BASE_HEAD0, T_FLANGE_COIL

#: The pointer on the coil robot's flange: a 120 mm stylus along the flange's z.
T_FLANGE_TIP = make_transform(np.eye(3), [0.0, 0.0, 0.12])
#: Marked points: head-frame directions (from the centre) on the head's left and top, where
#: the coil robot reaches; the mark is where that ray leaves the mesh.
MARK_DIRECTIONS = {
    "left_temple": (0.45, 0.85, 0.25),
    "left_parietal": (-0.10, 0.75, 0.65),
    "vertex": (0.05, 0.15, 1.0),
    "left_occipital": (-0.60, 0.65, 0.35),
    "forehead_left": (0.85, 0.35, 0.45),
    "left_crown": (-0.35, 0.45, 0.85),
    "right_parietal": (-0.1, -0.5, 0.85),
    "occiput": (-0.95, 0.1, 0.3),
    "forehead": (0.9, -0.1, 0.4),
    "left_ear_top": (0.0, 0.9, 0.1),
}
#: Phantom poses: turns of the head about its centre (deg, extrinsic xyz in the head frame).
POSE_TURNS_DEG = (
    (0, 0, 0),
    (0, 0, 25),
    (0, 0, -25),
    (0, 20, 0),
    (0, -15, 0),
    (20, 0, 0),
    (-20, 0, 0),
    (-12, 12, 18),
    (12, -12, -18),
    (15, 15, -12),
    (-15, -10, 15),
    (8, -18, 22),
)


def marks(head) -> dict[str, np.ndarray]:
    """Mark points (3,) m and outward normals (3,) on a ``HeadShape``, by ray casting."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(head.vertices.astype(np.float32))
    mesh.triangle.indices = o3d.core.Tensor(head.triangles.astype(np.int32))
    scene.add_triangles(mesh)
    out = {}
    for name, d in MARK_DIRECTIONS.items():
        d = np.asarray(d, float) / np.linalg.norm(d)
        # From outside toward the centre: the first hit is the outer surface.
        ray = np.concatenate([d * 0.5, -d])[None].astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor(ray))
        t = float(hit["t_hit"].numpy()[0])
        n = hit["primitive_normals"].numpy()[0].astype(float)
        n = n if n @ d > 0 else -n
        out[name] = (d * 0.5 - d * t, n / np.linalg.norm(n))
    return out


def touch_session(
    model: str = "ur5",
    seed: int = 0,
    n_poses: int = 12,
    touch_mm: float = 0.1,
    joint_noise_rad: float = 2e-5,
    T_base_phantombase: np.ndarray | None = None,
    T_flange_head: np.ndarray | None = None,
    turns_deg=POSE_TURNS_DEG,
) -> dict:
    """A touch session (``services/evaluation/calibrate.py``'s format) of the simulated rig."""
    from tmsbot.sim.head_library import head_shape
    from tmsbot.sim.phantom_acceptance import target_in_head

    rng = np.random.default_rng(seed)
    X = PHANTOM_BASES[model] if T_base_phantombase is None else T_base_phantombase
    Y = T_FLANGE_HEAD if T_flange_head is None else T_flange_head
    head = head_shape("average", seed=0)
    points = marks(head)
    poses = []
    q_coil = Q_HOME.copy()
    for turn in list(turns_deg)[:n_poses]:
        T_turn = make_transform(
            Rotation.from_euler("xyz", turn, degrees=True).as_matrix(), [0, 0, 0]
        )
        T_base_head = T_BASE_HEAD0 @ T_turn
        q_p = home_joints(model, T_base_head, X, Y)
        # What the head truly is at those joints (the URDF's FK = DH to 3e-5 mm).
        T_base_head = X @ kin.forward(q_p, model) @ Y
        touches = []
        for name, (p, n) in points.items():
            tip = T_base_head[:3, :3] @ p + T_base_head[:3, 3]
            tip = tip + rng.normal(0.0, touch_mm * 1e-3, 3)
            z = -(T_base_head[:3, :3] @ n)  # the stylus points into the head
            x = np.cross([0.0, 0.0, 1.0], z)
            x /= np.linalg.norm(x)
            R = np.column_stack([x, np.cross(z, x), z])
            T_base_tip = make_transform(R, tip)
            q = kin.nearest(T_base_tip, q_coil, "ur5", T_flange_tool=T_FLANGE_TIP)
            if q is None:
                continue
            touches.append(
                {"point": name, "q_coil": (q + rng.normal(0, joint_noise_rad, 6)).tolist()}
            )
        poses.append(
            {"q_phantom": (q_p + rng.normal(0, joint_noise_rad, 6)).tolist(), "touches": touches}
        )
    return {
        "format": "tmsbot-touches/1",
        "coil_model": "ur5",
        "phantom_model": model,
        "T_flange_tip": T_FLANGE_TIP.tolist(),
        "T_flange_coil": T_FLANGE_COIL.tolist(),
        "T_head_target": target_in_head().tolist(),
        "points_head_m": {k: v[0].tolist() for k, v in points.items()},
        "poses": poses,
        "truth": {
            "T_base_phantombase": np.asarray(X).tolist(),
            "T_flange_head": np.asarray(Y).tolist(),
        },
    }


def flange_of(T_base_head: np.ndarray, model: str = "ur5") -> np.ndarray:
    """The phantom flange for a head pose (re-exported for tests)."""
    return flange_goal(T_base_head, PHANTOM_BASES[model], T_FLANGE_HEAD)
