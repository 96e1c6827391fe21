"""One-shot clinic frames for tests and benches: ``ClinicRig`` renders a head in the clinic,
without the arm, as a sequence from one renderer; ``render_clinic_frame`` one seeded frame.

A rig's frames come from one renderer, so the sensor's noise keeps its time correlation;
``sim.world.SimWorld(scene="clinic")`` instead adds the scene to the full rig.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tmsbot.schemas.geometry import check_transform, invert
from tmsbot.sim.clinic import ClinicScene
from tmsbot.sim.clinic_layout import clinic_layout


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
