"""Pseudo-real row: a head that turns about its neck while a seated body, a headrest and a wall
stay still, rendered by the simulator's depth renderer, tracked by ``HeadTracker``.

The scene (camera frame = world frame, the camera still): a library head (``head_library``)
facing the camera at the noise profile's distance, a still torso with shoulders (a rounded
superellipsoid below the head), a still neck (a cylinder from under the jaw into the torso), a
still headrest touching the back of the head, and a wall behind. The head turns and nods about
a neck pivot (below and behind the head centre) and drifts sideways: 10 deg yaw, 5 deg nod and
8 mm, over 6 s, the motion measured on a real Kinect frame in issue 28. The truth is the
skull's pose; errors are scored as ``head_tracking.py`` scores them (motion relative to the
first tracked frame, ``recorder.evaluate.tracking_error``).

The tracker runs with its defaults (the localiser's default band, which holds the wall;
with a band cut 0.3 m behind the head every row was the same to the last digit).

``--clinic`` renders the same head motion in the simulator's clinic scene instead
(``sim.clinic_rig.ClinicRig``, layout ``--seed``: a breathing torso, a neck that bends with the
head, the chair, walls, cabinet and cart).

Usage: ``python tests/bench/seated_head.py [--head average] [--noise nominal] [--seed 1]
[--no-body | --clinic [--bump-at FRAME] | --blank-body] [--legacy]``; prints one JSON
object (errors, LOST frames, per-frame wall and thread-CPU ms of ``update``, the pose's
latency, the thread-CPU ms of the work deferred to ``fuse_pending``, frames flagged
``camera_moved``). ``--blank-body`` tracks the body's frames with every non-head pixel
blanked: the head alone with the same sensor noise, the fair comparison. ``--bump-at`` knocks
the clinic's camera by 2 mm / 0.2 deg from that frame on and reports how many frames later it
was flagged (and the flags before it). ``--legacy`` runs the tracker without the body
segmentation and the camera-motion watch (``segment.enabled``, ``camera_motion.enabled``
False), the tracker before them.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from tmsbot.services.recorder.evaluate import head_offset, tracking_error  # noqa: E402
from tmsbot.sim.kinect import DepthRenderer, Intrinsics  # noqa: E402

K = Intrinsics()
#: Head frame (+x nose, +y left ear, +z up) to camera (x right, y down, z forward): facing it.
R_CAM_FACING = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
HOLD = 10  # still frames before the motion starts (the reference needs 8)
FPS = 30.0
DURATION_S = 6.0
#: The neck pivot in the head frame (m): below the ear axis and behind it (the upper cervical
#: joints), so a turn or nod moves the face sideways / forward as a real one does.
NECK_PIVOT_HEAD_M = np.array([-0.02, 0.0, -0.07])
WALL_BEHIND_M = 0.5  # the wall is this far behind the head centre


def _superellipsoid(half_m, exponent: float, subdivisions: int = 4):
    """Vertices (V, 3) and triangles (F, 3) of a superellipsoid of half-axes ``half_m`` (3,)."""
    from tmsbot.sim.head_model import _icosphere

    d, f = _icosphere(subdivisions)
    a = np.asarray(half_m, float)
    r = (np.sum(np.abs(d / a) ** exponent, axis=1)) ** (-1.0 / exponent)
    return d * r[:, None], f.astype(np.int32)


def _cylinder(radius_m: float, z0_m: float, z1_m: float, n: int = 48):
    """A capped cylinder along z (vertices, triangles), outward wound."""
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius_m * np.cos(a), radius_m * np.sin(a)], axis=1)
    v = np.vstack(
        [np.c_[ring, np.full(n, z0_m)], np.c_[ring, np.full(n, z1_m)], [[0, 0, z0_m], [0, 0, z1_m]]]
    )
    tri = []
    for i in range(n):
        j = (i + 1) % n
        tri += [(i, j, n + j), (i, n + j, n + i), (2 * n, j, i), (2 * n + 1, n + i, n + j)]
    return v, np.array(tri, dtype=np.int32)


def _box(lo, hi):
    """An axis-aligned box (vertices, triangles)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tri = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return v, np.array(tri, dtype=np.int32)


def _transform(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def neck_motion(t_s: float, yaw_deg=10.0, nod_deg=5.0, shift_m=0.008) -> np.ndarray:
    """``T_head0_head(t)`` (4, 4): yaw and nod about the neck pivot plus a sideways shift.

    Smooth and zero at t = 0: yaw ``yaw_deg * sin(2 pi t / 6 s)``, nod ``nod_deg * sin(2 pi
    t / 4 s)``, shift along the head's y (the camera's x) ``shift_m * (1 - cos(pi t / 6 s)) / 2``.
    """
    from scipy.spatial.transform import Rotation

    yaw = np.radians(yaw_deg) * np.sin(2 * np.pi * t_s / DURATION_S)
    nod = np.radians(nod_deg) * np.sin(2 * np.pi * t_s / 4.0)
    R = Rotation.from_euler("zy", [yaw, nod]).as_matrix()
    p = NECK_PIVOT_HEAD_M
    shift = np.array([0.0, shift_m * 0.5 * (1 - np.cos(np.pi * t_s / DURATION_S)), 0.0])
    return _transform(R, p - R @ p + shift)


def add_body(r: DepthRenderer, T_cam_head0: np.ndarray, head) -> None:
    """Add the still torso, neck, headrest and wall for a head whose rest pose is
    ``T_cam_head0``; every part is placed in the head's rest frame (x nose, z up)."""
    back = float(-head.vertices[:, 0].min())  # the back of the skull behind the centre (m)
    parts = {
        # shoulders 0.42 m wide, chest 0.22 m deep, top of the shoulders 0.2 m below the centre
        "torso": (_superellipsoid((0.11, 0.21, 0.26), 3.5), (-0.03, 0.0, -0.43)),
        # neck: radius 5.5 cm, from inside the head (behind the jaw) into the torso
        "neck": (_cylinder(0.055, -0.30, -0.05), (-0.025, 0.0, 0.0)),
        # headrest: a pad 6 cm thick, its front just touching the back of the skull
        "headrest": (_box((-0.06, -0.13, -0.12), (0.0, 0.13, 0.07)), (-back + 0.002, 0.0, 0.0)),
    }
    for name, ((v, f), offset) in parts.items():
        r.add_mesh(name, v + np.asarray(offset), f)
        r.set_pose(name, T_cam_head0)
    # The wall: a plane facing the camera, WALL_BEHIND_M behind the head centre.
    z = float(T_cam_head0[2, 3]) + WALL_BEHIND_M
    v, f = _box((-1.5, -1.2, z), (1.5, 1.2, z + 0.05))
    r.add_mesh("wall", v, f)
    r.set_pose("wall", np.eye(4))


def render_seated(
    head_name="average", noise="nominal", seed=1, body=True, n_frames=None, blank_body=False
):
    """[(stamp_ns, depth_mm (H, W) uint16, T_cam_head_true (4, 4))] at 30 Hz: ``HOLD`` still
    frames, then :func:`neck_motion` over ``DURATION_S``; with the body and room when ``body``.

    ``blank_body``: every pixel whose surface is not the head is set to 0 (no return) after
    the sensor model ran, so the frames are the head alone with the very noise of the body's
    frames (the sensor model's random draws depend on the scene: a scene without the body has
    another noise realisation, 0.1-0.15 mm RMS apart on this motion).
    """
    from tmsbot.sim.head_library import head_shape
    from tmsbot.sim.kinect_noise import sensor_profile

    prof = sensor_profile(noise)
    head = head_shape(head_name)
    if not prof.hair:
        head = head.with_hair(0.0)
    r = DepthRenderer(K, prof, seed=seed)
    r.add_mesh("head", head.vertices, head.triangles, ir_absorbing=head.ir_absorbing)
    T0 = _transform(R_CAM_FACING, [0.02, -0.03, prof.head_distance_m])
    if body:
        add_body(r, T0, head)
    n = n_frames or HOLD + int(DURATION_S * FPS)
    out = []
    for k in range(n):
        t_s = max(0.0, (k - HOLD) / FPS)
        T = T0 @ neck_motion(t_s)
        r.set_pose("head", T)
        f = r.render(np.eye(4), with_truth=blank_body, with_ir=False)
        depth = f.depth_mm
        if blank_body:
            depth = np.where(f.object_ids == r.names.index("head"), depth, 0).astype(np.uint16)
        out.append((int(k * 1e9 / FPS), depth, T))
    return out


def camera_bump() -> np.ndarray:
    """``T_cam0_cam`` (4, 4) of a knock: 2 mm and 0.2 deg, each along an oblique axis."""
    from scipy.spatial.transform import Rotation

    rotvec = np.radians(0.2) * np.array([0.6, 0.8, 0.0])
    return _transform(Rotation.from_rotvec(rotvec).as_matrix(), 0.002 * np.array([0.6, 0.0, 0.8]))


def render_clinic(
    head_name="average",
    noise="nominal",
    seed=1,
    n_frames=None,
    bump_at=None,
    blank_body=False,
    view_margin_m=None,
):
    """The same head motion in the simulator's clinic (``sim.clinic_rig.ClinicRig``, layout
    ``seed``): torso breathing and drifting, the neck bending with the head, chair, headrest,
    walls, cabinet, cart; same output as :func:`render_seated` (the truth in the camera that
    saw the frame). ``bump_at``: from this frame on the camera is knocked by
    :func:`camera_bump`; ``blank_body`` as in :func:`render_seated` (the frame's head mask);
    ``view_margin_m``: only the view around the seated head is cast and measured, as the
    simulator's clinic does (``sim.world.SimWorld(view_margin_m=...)``), None the whole image."""
    from tmsbot.sim.clinic_rig import ClinicRig
    from tmsbot.sim.world import view_box

    rig = ClinicRig(seed, head_name, noise)
    T_world_cam0 = rig.T_world_cam.copy()
    if view_margin_m is not None:
        radius = float(np.linalg.norm(rig.head_vertices, axis=1).max()) + view_margin_m
        seat_cam = (np.linalg.inv(T_world_cam0) @ rig.T_world_head0)[:3, 3]
        rig.renderer.clip = view_box(rig.intrinsics, seat_cam, radius)
        rig.renderer.outside_clip_frames = 8  # the rest of the image as SimWorld fills it
    n = n_frames or HOLD + int(DURATION_S * FPS)
    out = []
    for k in range(n):
        if bump_at is not None and k >= bump_at:
            rig.T_world_cam = T_world_cam0 @ camera_bump()
        t_s = max(0.0, (k - HOLD) / FPS)
        f = rig.frame(k / FPS, rig.T_world_head0 @ neck_motion(t_s))
        depth = (
            np.where(f.masks["head"], f.depth_mm, 0).astype(np.uint16) if blank_body else f.depth_mm
        )
        out.append((int(k * 1e9 / FPS), depth, f.T_cam_head))
    return out


def tracker_settings(noise: str = "nominal", legacy: bool = False):
    """The tracker's defaults (``noise`` is unused: kept so callers name the profile);
    ``legacy`` turns the body segmentation and the camera-motion watch off."""
    from tmsbot.services.head_tracker.tracker import TrackerSettings

    del noise
    s = TrackerSettings()
    if legacy:
        s = replace(
            s,
            segment=replace(s.segment, enabled=False),
            camera_motion=replace(s.camera_motion, enabled=False),
        )
    return s


def track(frames, settings, intrinsics=K, camera_flags=None):
    """(tracker, [T_cam_head or None], [(wall ms, cpu ms, deferred cpu ms)]) over ``frames``:
    the pose's latency is ``update``'s (the node publishes, then calls ``fuse_pending``: the
    deferred work, fusion, segmentation and the camera-motion check). ``camera_flags``: a
    list that gets each frame's ``camera_moved``."""
    from tmsbot.services.head_tracker.tracker import TRACKING, HeadTracker

    tracker = HeadTracker(intrinsics, settings)
    poses, ms = [], []
    for stamp, depth, _ in frames:
        t0, c0 = time.perf_counter(), time.thread_time()
        res = tracker.update(depth, stamp)
        t1, c1 = time.perf_counter(), time.thread_time()
        tracker.fuse_pending()
        ms.append(((t1 - t0) * 1e3, (c1 - c0) * 1e3, (time.thread_time() - c1) * 1e3))
        poses.append(res.T_cam_head if res.state == TRACKING else None)
        if camera_flags is not None:
            camera_flags.append(res.camera_moved)
    return tracker, poses, ms


def score(poses, frames) -> dict:
    """RMS / max errors (mm, deg) from the first tracked frame on, and LOST frames after it."""
    k0 = next((i for i, p in enumerate(poses) if p is not None), None)
    if k0 is None:
        return {"tracked": False, "rms_mm": None, "rms_deg": None, "lost_frames": len(poses)}
    pairs = [(e, f[2]) for e, f in zip(poses[k0:], frames[k0:], strict=True) if e is not None]
    E, T = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    mm, deg = tracking_error(E, T, head_offset(E[0], T[0]))
    r = lambda x: round(float(x), 4)  # noqa: E731
    return {
        "tracked": True,
        "first_tracked_frame": k0,
        "rms_mm": r(np.sqrt(np.mean(mm**2))),
        "rms_deg": r(np.sqrt(np.mean(deg**2))),
        "max_mm": r(mm.max()),
        "max_deg": r(deg.max()),
        "lost_frames": sum(p is None for p in poses[k0:]),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--head", default="average")
    ap.add_argument("--noise", default="nominal")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-body", action="store_true", help="the head alone (no body, no room)")
    ap.add_argument("--clinic", action="store_true", help="the simulator's clinic scene")
    ap.add_argument(
        "--bump-at", type=int, default=None, metavar="FRAME",
        help="with --clinic: knock the camera by 2 mm / 0.2 deg from this frame on",
    )  # fmt: skip
    ap.add_argument(
        "--blank-body", action="store_true",
        help="the body's frames with every non-head pixel blanked (the head alone, same noise)",
    )  # fmt: skip
    ap.add_argument(
        "--view-margin", type=float, default=None, metavar="M",
        help="with --clinic: only the view within M metres of the head (the simulator's clinic "
        "view), not the whole image",
    )  # fmt: skip
    ap.add_argument("--legacy", action="store_true", help="no body segmentation")
    ap.add_argument(
        "--smooth-accel", default="", metavar="DEG_S2,M_S2",
        help="the pose filter's acceleration spread (head-tracker smooth_accel_deg_s2, _m_s2)",
    )  # fmt: skip
    a = ap.parse_args(argv)
    if a.clinic:
        frames = render_clinic(
            a.head, a.noise, a.seed, bump_at=a.bump_at, blank_body=a.blank_body,
            view_margin_m=a.view_margin,
        )  # fmt: skip
    else:
        frames = render_seated(a.head, a.noise, a.seed, not a.no_body, blank_body=a.blank_body)
    settings = tracker_settings(a.noise, a.legacy)
    if a.smooth_accel:
        deg, m = (float(x) for x in a.smooth_accel.split(","))
        settings = replace(
            settings,
            smoothing=replace(
                settings.smoothing, accel_sigma_rad_s2=float(np.radians(deg)), accel_sigma_m_s2=m
            ),
        )
    flags: list[bool] = []
    tracker, poses, ms = track(frames, settings, camera_flags=flags)
    k0 = next((i for i, p in enumerate(poses) if p is not None), len(poses))
    wall = np.array([m[0] for m in ms[k0 + 1 :]] or [np.nan])
    cpu = np.array([m[1] for m in ms[k0 + 1 :]] or [np.nan])
    deferred = np.array([m[2] for m in ms[k0 + 1 :]] or [np.nan])
    out = {
        "scene": "clinic" if a.clinic else "head_only" if a.no_body else "seated_head",
        "blank_body": a.blank_body,
        "head": a.head,
        "noise": a.noise,
        "seed": a.seed,
        "legacy": a.legacy,
        "view_margin_m": a.view_margin,
        "smooth_accel": a.smooth_accel or None,
        "frames": len(frames),
        **score(poses, frames),
        "median_ms": round(float(np.median(wall)), 3),
        "median_cpu_ms": round(float(np.median(cpu)), 3),
        "p95_cpu_ms": round(float(np.percentile(cpu, 95)), 3),
        "median_deferred_cpu_ms": round(float(np.median(deferred)), 3),
        "camera_flagged_frames": int(sum(flags)),
        "reference_points": None
        if tracker.reference is None
        else len(tracker.reference.points_head),
    }
    if a.bump_at is not None:
        out["bump_at"] = a.bump_at
        out["camera_flagged_before_bump"] = int(sum(flags[: a.bump_at]))
        after = [k for k in range(a.bump_at, len(flags)) if flags[k]]
        out["camera_flag_delay_frames"] = after[0] - a.bump_at if after else None
    print(json.dumps(out))


if __name__ == "__main__":
    main()
