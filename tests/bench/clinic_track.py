"""Benchmark: the head tracker on a head moving in the simulator's clinic, scored as a coil
taught on it would see it; prints one JSON object.

The frames are those the simulator's clinic sends (``sim.clinic_rig.ClinicRig`` with the clinic's
view: the head's surroundings cast each frame, the static room from the first 8 whole frames,
``SimWorld(view_margin_m=0.15)``); the head follows a motion profile of ``sim.motion`` (as the
demo's ``--profile``) from its seat. The tracker runs with its defaults, or with the pose
filter's acceleration spread given by ``--smooth-accel DEG_S2,M_S2`` (several, ``;``-separated,
each scored on the same frames).

Scored as the demo's coil sees it: the tracking error's offset is taught at 1.0-1.5 s after the
first tracked frame (its mean there, as the compensator's teach fits 0.5 s of poses) and the
error after it is measured at a point 9 cm from the head's centre (near C3: ``(0, 0.07,
0.06)`` m in the head frame), rotation and translation; ``coil_mm`` and ``coil_max_mm`` are
that point's RMS and max, ``rms_deg`` and ``rms_mm`` the rotation and the origin's.

Run: ``python tests/bench/clinic_track.py [--head average] [--motion random_smooth]
[--motion-seed 0] [--layout 1] [--noise nominal] [--frames 450] [--smooth-accel 200,0.2;30,0.02]``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

FPS = 30.0
HOLD = 10  # still frames before the motion (the reference is built on them)
LEVER_M = np.array([0.0, 0.07, 0.06])


def render(head, motion, motion_seed, layout, noise, n_frames, view_margin_m=0.15):
    """[(stamp_ns, depth_mm, T_cam_head)] of the clinic, the head moving by ``motion``."""
    from tmsbot.sim.clinic_rig import ClinicRig
    from tmsbot.sim.motion import make_profile
    from tmsbot.sim.world import view_box

    rig = ClinicRig(layout, None if head == "default" else head, noise)
    radius = float(np.linalg.norm(rig.head_vertices, axis=1).max()) + view_margin_m
    seat_cam = (np.linalg.inv(rig.T_world_cam) @ rig.T_world_head0)[:3, 3]
    rig.renderer.clip = view_box(rig.intrinsics, seat_cam, radius)
    rig.renderer.outside_clip_frames = 8
    kw = {"seed": motion_seed} if motion == "random_smooth" else {}
    profile = make_profile(motion, **kw)
    out = []
    for k in range(HOLD + n_frames):
        t_s = max(0.0, (k - HOLD) / FPS)
        f = rig.frame(k / FPS, rig.T_world_head0 @ profile.pose(t_s))
        out.append((int(k * 1e9 / FPS), f.depth_mm, f.T_cam_head))
    return out


def taught_errors(poses, frames) -> dict:
    """The error a coil taught 1.0-1.5 s after the first tracked frame sees (see the module)."""
    from scipy.spatial.transform import Rotation

    from tmsbot.services.recorder.evaluate import head_offset

    k0 = next((i for i, p in enumerate(poses) if p is not None), None)
    if k0 is None:
        return {"tracked": False}
    idx = [i for i in range(k0, len(poses)) if poses[i] is not None]
    E = np.array([poses[i] for i in idx])
    T = np.array([frames[i][2] for i in idx])
    D = np.linalg.inv(T @ head_offset(E[0], T[0])) @ E
    rv = Rotation.from_matrix(D[:, :3, :3]).as_rotvec()
    t = D[:, :3, 3]
    teach = slice(int(1.0 * FPS), int(1.5 * FPS))
    dr, dt = rv[teach.stop :] - rv[teach].mean(0), t[teach.stop :] - t[teach].mean(0)
    coil = dt + np.cross(dr, LEVER_M)  # small angles

    def rms(a):
        return float(np.sqrt((a**2).sum(1).mean()))

    return {
        "tracked": True,
        "lost_frames": sum(p is None for p in poses[k0:]),
        "rms_deg": round(float(np.degrees(rms(dr))), 3),
        "rms_mm": round(1e3 * rms(dt), 3),
        "coil_mm": round(1e3 * rms(coil), 3),
        "coil_max_mm": round(1e3 * float(np.linalg.norm(coil, axis=1).max()), 3),
    }


def track(frames, settings):
    """Poses (T_cam_head or None) and update CPU times (ms) of the tracker over ``frames``."""
    from tmsbot.services.head_tracker.tracker import TRACKING, HeadTracker
    from tmsbot.sim.kinect import KINECT_V2

    tracker = HeadTracker(KINECT_V2, settings)
    poses, cpu = [], []
    for stamp, depth, _ in frames:
        c0 = time.thread_time()
        r = tracker.update(depth, stamp)
        cpu.append((time.thread_time() - c0) * 1e3)
        tracker.fuse_pending()
        poses.append(r.T_cam_head if r.state == TRACKING else None)
    return poses, cpu


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--head", default="average", help="a head_library name or 'default'")
    ap.add_argument("--motion", default="random_smooth")
    ap.add_argument("--motion-seed", type=int, default=0)
    ap.add_argument("--layout", type=int, default=1, help="sim.clinic layout (and noise) seed")
    ap.add_argument("--noise", default="nominal")
    ap.add_argument("--frames", type=int, default=450)
    ap.add_argument("--smooth-accel", default="", help="DEG_S2,M_S2[;DEG_S2,M_S2...]")
    a = ap.parse_args(argv)
    from tmsbot.services.head_tracker.tracker import TrackerSettings

    frames = render(a.head, a.motion, a.motion_seed, a.layout, a.noise, a.frames)
    rows = {}
    variants = [v for v in a.smooth_accel.split(";") if v] or [""]
    for v in variants:
        s = TrackerSettings()
        if v:
            deg, m = (float(x) for x in v.split(","))
            s = replace(
                s,
                smoothing=replace(
                    s.smoothing, accel_sigma_rad_s2=float(np.radians(deg)), accel_sigma_m_s2=m
                ),
            )
        poses, cpu = track(frames, s)
        rows[v or "defaults"] = taught_errors(poses, frames) | {
            "median_cpu_ms": round(float(np.median(cpu[HOLD + 1 :])), 3)
        }
    out = {
        "head": a.head, "motion": a.motion, "motion_seed": a.motion_seed, "layout": a.layout,
        "noise": a.noise, "frames": len(frames), "rows": rows,
    }  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
