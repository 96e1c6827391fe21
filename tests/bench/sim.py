"""Benchmark: the simulator's sustained frame rate, and its depth renderer against PyBullet's
TinyRenderer on the same scene; prints one JSON object.

1. Sustained: ``SimWorld`` as the ``sim`` service runs it (robot step + a noisy depth and IR frame
   at 30 Hz, head moving (``random_smooth``), arm moving; the arm's links cast only where they can
   hide the head or coil): achieved rate, render time, CPU share of one core.
2. Same scene, same output: the head (20k triangles), the coil and the UR5's collision meshes, at
   the poses ``SimWorld`` gives them at ``--samples`` instants of the same motion, seen from the
   same camera (``T_BASE_CAM``, Kinect v2 intrinsics, 512x424), rendered as a depth image in mm:
   - ours: ``DepthRenderer`` with every mesh cast over the whole image (no occluder-only
     shortcut, which TinyRenderer cannot take), noise off, no IR;
   - peer: ``pybullet.getCameraImage(renderer=ER_TINY_RENDERER, flags=ER_NO_SEGMENTATION_MASK)``
     on the same triangles as visual shapes, its depth buffer turned into metric depth (mm).
     TinyRenderer always rasterises the RGB image too: no flag turns it off;
   - ours as the sim runs it (links cast only inside the head's and coil's rectangle), a row of
     its own: the same image where the head and coil are, without the arm elsewhere.
   Both images are compared pixel by pixel (hit masks' intersection over union; depth difference
   where both hit), so the two really rendered the same thing.
Timings are medians on a shared 2-core machine: expect 10-20 % run to run.

Run: ``python tests/bench/sim.py [--duration-s 10] [--samples 60]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import psutil

NEAR_M, FAR_M = 0.5, 4.5  # the Kinect v2's range, as ``KinectNoise`` limits it


def arm_target(t_s: float) -> np.ndarray:
    """UR5 joint goal (6,) rad at ``t_s``: small sinusoids around ``Q_HOME``, within jump limits."""
    from tmsbot.sim.world import Q_HOME

    q_amp = np.array([0.05, 0.05, 0.05, 0.1, 0.1, 0.1])
    return Q_HOME + q_amp * np.sin(2.0 * np.pi * 0.2 * t_s)


def sustained(
    duration_s: float, rate_hz: float, scene: str = "empty", noise: str | None = None
) -> dict:
    """Run ``SimWorld`` at ``rate_hz`` for ``duration_s`` of wall time as the sim service does
    (``scene``: empty or clinic; ``noise``: a Kinect v2 profile name, None the simple model)."""
    from tmsbot.sim.motion import make_profile
    from tmsbot.sim.world import SimWorld

    proc = psutil.Process()
    world = SimWorld(profile=make_profile("random_smooth", seed=0), scene=scene, noise=noise)
    try:
        world.render()  # warm-up
        period = 1.0 / rate_hz
        render_ms, step_ms = [], []
        frames, late = 0, 0
        cpu0 = proc.cpu_times()
        wall0 = time.perf_counter()
        next_t = wall0
        while True:
            now = time.perf_counter()
            if now - wall0 >= duration_s:
                break
            if now < next_t:
                time.sleep(next_t - now)
            t_sim = time.perf_counter() - wall0
            world.robot.command(arm_target(t_sim), stamp_ns=frames)
            a = time.perf_counter()
            world.step(t_sim)
            b = time.perf_counter()
            world.render(with_truth=False)
            c = time.perf_counter()
            step_ms.append((b - a) * 1e3)
            render_ms.append((c - b) * 1e3)
            frames += 1
            next_t += period
            if time.perf_counter() > next_t:
                late += 1
                next_t = time.perf_counter()
        wall = time.perf_counter() - wall0
        cpu1 = proc.cpu_times()
    finally:
        world.close()
    cpu_s = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    return {
        "scene": f"{scene}: head (20k tris) + coil + UR5 links as occluders, depth + IR",
        "noise": noise or "simple",
        "duration_s": round(wall, 2),
        "target_hz": rate_hz,
        "achieved_hz": round(frames / wall, 2),
        "late_frames": late,
        "render_ms_mean": round(float(np.mean(render_ms)), 2),
        "render_ms_p50": round(float(np.percentile(render_ms, 50)), 2),
        "render_ms_p99": round(float(np.percentile(render_ms, 99)), 2),
        "step_ms_mean": round(float(np.mean(step_ms)), 3),
        "cpu_percent_of_one_core": round(100.0 * cpu_s / wall, 1),
    }


def _gl_view_projection(T_world_cam: np.ndarray, k) -> tuple[list[float], list[float]]:
    """PyBullet (OpenGL, column-major) view and projection matrices of an OpenCV camera.

    ``T_world_cam`` (4, 4): OpenCV camera (z forward, y down) in the world. ``k``: intrinsics
    with the principal point at the image centre and square pixels (the Kinect v2 model's).
    """
    import pybullet as pb

    if abs(k.cx - (k.width - 1) / 2) > 1e-9 or abs(k.cy - (k.height - 1) / 2) > 1e-9:
        raise ValueError("the peer's projection needs the principal point at the image centre")
    T_world_gl = T_world_cam @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL: looks along -z, y up
    view = np.linalg.inv(T_world_gl).T.reshape(-1).tolist()  # column-major
    fov_y_deg = float(np.degrees(2.0 * np.arctan(k.height / 2.0 / k.fy)))
    proj = pb.computeProjectionMatrixFOV(fov_y_deg, k.width / k.height, NEAR_M, FAR_M)
    return view, list(proj)


def same_scene(samples: int) -> dict:
    """Render the same depth images with ours and TinyRenderer; time both and compare them."""
    import pybullet as pb
    from scipy.spatial.transform import Rotation

    from tmsbot.robot.coil import coil_mesh
    from tmsbot.sim.kinect import KINECT_V2, DepthRenderer, KinectNoise
    from tmsbot.sim.motion import make_profile
    from tmsbot.sim.world import SimWorld, _link_collision_meshes

    world = SimWorld(profile=make_profile("random_smooth", seed=0), render_robot=False)
    ours = DepthRenderer(KINECT_V2, noise=KinectNoise.off())
    meshes = {"head": (world.head_vertices, world.head_triangles), "coil": coil_mesh()}
    meshes.update({f"link:{n}": vf for n, vf in _link_collision_meshes("ur5").items()})
    # The sim's own shortcut as a second row: links cast only where they can hide head or coil.
    ours_occ = DepthRenderer(KINECT_V2, noise=KinectNoise.off())
    for name, (v, f) in meshes.items():
        ours.add_mesh(name, v, f)
        ours_occ.add_mesh(name, v, f, occluder_only=name.startswith("link:"))
    cid = pb.connect(pb.DIRECT)
    try:
        bodies = {}
        for name, (v, f) in meshes.items():
            shape = pb.createVisualShape(
                pb.GEOM_MESH,
                vertices=np.asarray(v, dtype=float).tolist(),
                indices=np.asarray(f, dtype=int).reshape(-1).tolist(),
                physicsClientId=cid,
            )
            bodies[name] = pb.createMultiBody(baseVisualShapeIndex=shape, physicsClientId=cid)
        view, proj = _gl_view_projection(world.T_base_cam, KINECT_V2)
        W, H = KINECT_V2.width, KINECT_V2.height
        flags = pb.ER_NO_SEGMENTATION_MASK
        ours_ms, occ_ms, tiny_ms, iou, diff_mm = [], [], [], [], []
        for i in range(samples + 1):  # the first sample warms both up and is not counted
            t_s = 0.5 * i
            world.robot.command(arm_target(t_s), stamp_ns=i)
            world.step(t_s)
            link_poses = world.robot.link_poses()
            T_base_coil = world.robot.T_base_tool0() @ world.T_flange_coil
            poses = {"head": world.T_base_head, "coil": T_base_coil}
            poses.update({n: link_poses[n[5:]] for n in meshes if n.startswith("link:")})
            for name, T in poses.items():
                ours.set_pose(name, T)
                ours_occ.set_pose(name, T)
                pb.resetBasePositionAndOrientation(
                    bodies[name],
                    T[:3, 3].tolist(),
                    Rotation.from_matrix(T[:3, :3]).as_quat().tolist(),
                    physicsClientId=cid,
                )
            t0 = time.perf_counter()
            depth_ours = ours.render(world.T_base_cam, with_truth=False, with_ir=False).depth_mm
            t1 = time.perf_counter()
            _, _, _, zbuf, _ = pb.getCameraImage(
                W, H, view, proj, renderer=pb.ER_TINY_RENDERER, flags=flags, physicsClientId=cid
            )
            zbuf = np.reshape(zbuf, (H, W))
            hit = zbuf < 1.0 - 1e-7
            depth_tiny = np.where(
                hit, 1e3 * FAR_M * NEAR_M / (FAR_M - (FAR_M - NEAR_M) * zbuf), 0.0
            )
            t2 = time.perf_counter()
            ours_occ.render(world.T_base_cam, with_truth=False, with_ir=False)
            t3 = time.perf_counter()
            if i == 0:
                continue
            ours_ms.append((t1 - t0) * 1e3)
            tiny_ms.append((t2 - t1) * 1e3)
            occ_ms.append((t3 - t2) * 1e3)
            a, b = depth_ours > 0, depth_tiny > 0
            iou.append((a & b).sum() / max(1, (a | b).sum()))
            diff_mm.append(np.abs(depth_ours[a & b] - depth_tiny[a & b]))
    finally:
        pb.disconnect(cid)
        world.close()
    diff = np.concatenate(diff_mm)
    return {
        "scene": "head (20k tris) + coil + 7 UR5 collision meshes, every mesh over the whole "
        "image, depth 512x424 in mm, random_smooth head, arm moving",
        "samples": samples,
        "ours_depth_ms_p50": round(float(np.median(ours_ms)), 2),
        "ours_depth_ms_mean": round(float(np.mean(ours_ms)), 2),
        "ours_links_as_occluders_depth_ms_p50": round(float(np.median(occ_ms)), 2),
        "peer_tinyrenderer_depth_ms_p50": round(float(np.median(tiny_ms)), 2),
        "peer_tinyrenderer_depth_ms_mean": round(float(np.mean(tiny_ms)), 2),
        "peer_over_ours_p50": round(float(np.median(tiny_ms) / np.median(ours_ms)), 2),
        "hit_mask_iou_min": round(float(np.min(iou)), 4),
        "depth_abs_diff_mm_median": round(float(np.median(diff)), 3),
        "depth_abs_diff_mm_p99": round(float(np.percentile(diff, 99)), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--rate-hz", type=float, default=30.0)
    ap.add_argument("--samples", type=int, default=60)
    ap.add_argument("--scene", choices=("empty", "clinic"), default="empty")
    ap.add_argument("--noise", default=None, help="Kinect v2 profile (default: simple model)")
    ap.add_argument("--sustained-only", action="store_true", help="skip the TinyRenderer part")
    args = ap.parse_args()
    out = {
        "bench": "sim",
        "cores": os.cpu_count(),
        "open3d_nthreads": 1,
        "sustained": sustained(args.duration_s, args.rate_hz, args.scene, args.noise),
    }
    if not args.sustained_only:
        out["same_scene_depth"] = same_scene(args.samples)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
