"""A synthetic registration case: a library head's T1 phantom as the MRI, and the same head
seen by the simulated Kinect v2 (nominal noise, hair the MRI does not see: sim/hair.py) as
the camera cloud, with the true ``T_cam_mri``. Shared by the registration tests and
tests/bench."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import invert
from tmsbot.services.navigator.head_model import ScalpSurface, scalp_from_volume
from tmsbot.sim.hair import hair_mesh
from tmsbot.sim.head_library import HeadShape, head_shape
from tmsbot.sim.kinect import DepthRenderer
from tmsbot.sim.kinect_noise import SensorProfile, sensor_profile
from tmsbot.sim.mri_phantom import T1Phantom, t1_phantom
from tmsbot.sim.world import look_at

#: The simulator's camera is 1.15 m from the head, in front of the face and above it.
VIEW_DIRECTION_HEAD = (1.0, 0.25, 0.45)


@dataclass
class Case:
    phantom: T1Phantom
    scalp: ScalpSurface
    cloud_m: np.ndarray
    T_cam_mri: np.ndarray
    target_mri_mm: np.ndarray  # a cortical point 20 mm below the scalp at C3

    def plan_matsimnibs(self) -> np.ndarray:
        """The C3 coil target of this MRI's head, 4 mm out, as a matsimnibs (RAS mm)."""
        c3 = self.phantom.head.scalp_target("c3")  # H, m; z into the head
        M = invert(self.phantom.T_head_mri) @ c3
        M[:3, 3] = 1e3 * M[:3, 3] - 4.0 * M[:3, 2]
        return M

    def coil_error(self, T_cam_mri: np.ndarray, matsimnibs: np.ndarray) -> tuple[float, float]:
        """(centre error mm, axis angle error deg) of the planned coil placed through
        ``T_cam_mri`` (``T_cam_coil = T_cam_mri @ T_mri_coil_m``) against the truth."""
        from tmsbot.schemas.geometry import pose_error
        from tmsbot.services.navigator.targets import T_mri_coil_m

        T = T_mri_coil_m(matsimnibs)
        d_m, a_rad = pose_error(T_cam_mri @ T, self.T_cam_mri @ T)
        return 1e3 * float(d_m), float(np.degrees(a_rad))

    def tre_mm(self, T_cam_mri: np.ndarray) -> float:
        q = np.append(self.target_mri_mm * 1e-3, 1.0)
        return float(1e3 * np.linalg.norm((T_cam_mri @ q)[:3] - (self.T_cam_mri @ q)[:3]))


def make_case(
    name: str = "average",
    seed: int = 0,
    frames: int = 10,
    voxel_mm: float = 2.0,
    mri_name: str | None = None,
    deface: bool = False,
    forehead_hair: bool = False,
    profile: str | SensorProfile = "nominal",
) -> Case:
    """The MRI of ``mri_name`` (default ``name``) and the camera's view of ``name``.

    The cloud is the mean of ``frames`` frames of a still head, depth-corrected as the camera
    service does with a fitted correction (here the model's own wiggling curve, which the
    fitted one follows to 0.13 mm).
    """
    phantom = t1_phantom(mri_name or name, voxel_mm=voxel_mm, deface=deface)
    scalp = scalp_from_volume(phantom.data, phantom.affine)
    # The camera's head: the same as the MRI's, or another subject's in the same place.
    head = phantom.head if mri_name in (None, name) else head_shape(name)
    renderer, T_world_cam = still_head_view(head, seed, profile, forehead_hair)
    total = count = None
    for _ in range(frames):
        z = renderer.render(T_world_cam, with_truth=False, with_ir=False).depth_mm.astype(float)
        total = z if total is None else total + z
        count = (z > 0).astype(int) if count is None else count + (z > 0)
    ok = count == frames
    z_m = np.where(ok, total / np.maximum(count, 1), 0.0)[ok] * 1e-3
    prof = sensor_profile(profile) if isinstance(profile, str) else profile
    z_m = z_m - prof.wiggle_m(z_m)
    k = renderer.intrinsics
    u, w = np.meshgrid(np.arange(k.width), np.arange(k.height))
    cloud = np.stack([(u[ok] - k.cx) / k.fx * z_m, (w[ok] - k.cy) / k.fy * z_m, z_m], axis=1)
    c3 = head.scalp_target("c3")
    q_head = np.append(c3[:3, 3] + 0.020 * c3[:3, 2], 1.0)
    target_mri_mm = 1e3 * (invert(phantom.T_head_mri) @ q_head)[:3]
    T_cam_mri = invert(T_world_cam) @ phantom.T_head_mri
    return Case(phantom, scalp, cloud, T_cam_mri, target_mri_mm)


def still_head_view(head: HeadShape, seed: int, profile, forehead_hair: bool):
    """A renderer holding ``head`` with hair (sim/hair.py) at the origin, and the camera's
    ``T_world_cam`` 1.15 m away along the navigator's view direction."""
    rng = np.random.default_rng(seed)
    v, tri, absorbing = hair_mesh(head, rng, forehead=forehead_hair)
    renderer = DepthRenderer(noise=profile, seed=seed)
    renderer.add_mesh("head", v, tri, ir_absorbing=absorbing)
    renderer.set_pose("head", np.eye(4))
    d = np.asarray(VIEW_DIRECTION_HEAD) / np.linalg.norm(VIEW_DIRECTION_HEAD)
    return renderer, look_at(1.15 * d, np.zeros(3))


def corrected_depth_m(
    head: HeadShape,
    n: int = 10,
    seed: int = 0,
    profile: str = "nominal",
    forehead_hair: bool = False,
):
    """``n`` depth images (H, W) float m of a still ``head`` (hair on, sim/hair.py),
    depth-corrected as the camera service does (0: no measurement), the renderer's intrinsics
    and ``T_world_cam``."""
    renderer, T_world_cam = still_head_view(head, seed, profile, forehead_hair)
    prof = sensor_profile(profile)
    images = []
    for _ in range(n):
        z = renderer.render(T_world_cam, with_truth=False, with_ir=False).depth_mm
        z_m = z.astype(float) * 1e-3
        images.append(np.where(z > 0, z_m - prof.wiggle_m(z_m), 0.0))
    return images, renderer.intrinsics, T_world_cam


def depth_images(
    head: HeadShape,
    n: int = 10,
    seed: int = 0,
    profile: str = "nominal",
    forehead_hair: bool = False,
):
    """``n`` depth images (H, W) uint16 mm of a still ``head`` (hair on, sim/hair.py),
    depth-corrected as the camera service does, the renderer's intrinsics and the true
    ``T_cam_head``."""
    images, k, T_world_cam = corrected_depth_m(head, n, seed, profile, forehead_hair)
    return [np.rint(z_m * 1e3).astype(np.uint16) for z_m in images], k, invert(T_world_cam)


def camera_frames(
    head: HeadShape,
    n: int = 10,
    seed: int = 0,
    profile: str = "nominal",
    forehead_hair: bool = False,
) -> tuple[list[np.ndarray], np.ndarray]:
    """``n`` depth frames of a still ``head`` (hair on, sim/hair.py) as camera-frame clouds
    (m), each depth-corrected as the camera service does, and the true ``T_cam_head``."""
    images, k, T_world_cam = corrected_depth_m(head, n, seed, profile, forehead_hair)
    clouds = []
    for z in images:
        w, u = np.nonzero(z > 0)
        z_m = z[w, u]
        clouds.append(np.stack([(u - k.cx) / k.fx * z_m, (w - k.cy) / k.fy * z_m, z_m], axis=1))
    return clouds, invert(T_world_cam)
