"""Benchmark: head localisation (``services/head_tracker/localise.py``) on seeded clinic scenes;
prints one JSON object.

Each seed renders one frame of ``sim.clinic_rig.render_clinic_frame``: the clinic of
``clinic_layout(seed)`` (torso, neck, chair and headrest, back wall 1.4-2.7 m and side wall,
floor, door frame, a cabinet at 1.5-1.7 m cut by the image border, a cart), the head
``HEAD_NAMES[seed % 5]`` of ``sim.head_library`` varied by ``head_seed=seed``, under each noise
profile (``nominal``, ``harsh``). On top of the clinic's own variation every seed moves the
camera and the head (``scene_poses``): the camera 0.8-1.4 m from the head, 10-35 deg above it,
+-20 deg around it, aimed up to 0.12 m off the head (so the head is not always in the image
centre); the head turned +-25 deg, nodded +-12 deg, rolled +-6 deg about its centre.

``localise_head`` runs with its default settings (the default band, 0.4-1.6 m). A hit is the
localised head centre (``HeadBox.centre_cam``) within ``--hit-mm`` (40 mm) of the true head
centre (``T_cam_head``'s origin), in 3-D. Seeds 0-99 are the ones the settings were tuned on;
from 100 on they are held out and reported apart ("held_out").

Timing: ``localise_head``'s wall time and its thread's CPU time per frame (median, p95, max
over the frames of a profile), one thread (``OMP_NUM_THREADS=1``, ``OPENBLAS_NUM_THREADS=1``);
on a shared machine the wall time includes waiting for a core, the CPU time does not.

Usage: ``python tests/bench/localise_clinic.py [--seeds 0:200] [--profiles nominal,harsh]
[--cache DIR] [--legacy REV] [--set NAME=VALUE ...]``. ``--cache DIR`` keeps the rendered
frames (``.npz``) so a rerun only localises (delete it when ``sim/clinic*.py`` change);
``--legacy REV`` instead runs the localiser of git revision ``REV`` (e.g. the band-based
filter before issue 28, ``2091960``) on the same frames; ``--set`` overrides a
``LocaliseSettings`` field (JSON value) for an ablation.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

PROFILES = ("nominal", "harsh")
HELD_OUT_FROM = 100


def scene_poses(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(T_world_cam, T_world_head)`` (4, 4) for ``seed``: the camera and head varied around
    ``sim.world``'s rest layout (see the module docstring)."""
    from scipy.spatial.transform import Rotation

    from tmsbot.sim.world import T_BASE_HEAD0, look_at

    rng = np.random.default_rng([int(seed), 0x10CA])
    head = T_BASE_HEAD0[:3, 3]
    # The patient faces the head frame's +x; the default camera sits in front, above, aside.
    R0 = T_BASE_HEAD0[:3, :3]
    dist = rng.uniform(0.8, 1.4)
    elev = np.radians(rng.uniform(10.0, 35.0))
    azim = np.radians(rng.uniform(-20.0, 20.0))
    d_head = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    eye = head + dist * (R0 @ d_head)
    aim = head + R0 @ np.array([0.0, rng.uniform(-0.12, 0.12), rng.uniform(-0.12, 0.08)])
    T_world_cam = look_at(eye, aim)
    yaw, nod, roll = np.radians(
        [rng.uniform(-25.0, 25.0), rng.uniform(-12.0, 12.0), rng.uniform(-6.0, 6.0)]
    )
    T_world_head = T_BASE_HEAD0.copy()
    T_world_head[:3, :3] = R0 @ Rotation.from_euler("zyx", [yaw, nod, roll]).as_matrix()
    return T_world_cam, T_world_head


def render(seed: int, profile: str, cache: str | None):
    """``(depth_mm (H, W) uint16, (fx, fy, cx, cy), head centre in the camera (3,) m, head)``."""
    from tmsbot.sim.head_library import HEAD_NAMES

    head = HEAD_NAMES[seed % len(HEAD_NAMES)]
    path = os.path.join(cache, f"{profile}_{seed:04d}.npz") if cache else None
    if path and os.path.exists(path):
        z = np.load(path)
        return z["depth_mm"], tuple(z["k"]), z["centre"], head
    from tmsbot.sim.clinic_rig import render_clinic_frame

    T_world_cam, T_world_head = scene_poses(seed)
    fr = render_clinic_frame(
        seed,
        head=head,
        noise=profile,
        T_world_head=T_world_head,
        T_world_cam=T_world_cam,
        head_seed=seed,
    )
    k = fr.intrinsics
    k4 = (k.fx, k.fy, k.cx, k.cy)
    centre = fr.T_cam_head[:3, 3].copy()
    if path:
        os.makedirs(cache, exist_ok=True)
        tmp = f"{path[:-4]}.{os.getpid()}.tmp.npz"  # renamed whole: a reader never sees half
        np.savez_compressed(tmp, depth_mm=fr.depth_mm, k=np.array(k4), centre=centre)
        os.replace(tmp, path)
    return fr.depth_mm, k4, centre, head


def legacy_localiser(rev: str):
    """``localise_head`` of git revision ``rev``, loaded from ``git show`` into a module."""
    import subprocess
    import sys
    import types

    src = subprocess.run(
        ["git", "show", f"{rev}:services/head_tracker/localise.py"],
        check=True,
        capture_output=True,
        text=True,
        cwd=os.path.dirname(os.path.abspath(__file__)),
    ).stdout
    mod = types.ModuleType("tmsbot.services.head_tracker._legacy_localise")
    mod.__package__ = "tmsbot.services.head_tracker"
    sys.modules[mod.__name__] = mod
    exec(compile(src, f"{rev}:localise.py", "exec"), mod.__dict__)
    return mod.localise_head


def summarise(rows: list[dict], hit_mm: float) -> dict:
    """Hits, misses and timing of rows of one profile and seed split."""
    if not rows:
        return {}
    err = np.array([r["err_mm"] for r in rows])
    ms = np.array([r["ms"] for r in rows])
    cpu = np.array([r["cpu_ms"] for r in rows])
    hits = int(np.sum(err <= hit_mm))
    worst = max(rows, key=lambda r: r["err_mm"])
    return {
        "hits": hits,
        "frames": len(rows),
        "misses": [
            {k: r[k] for k in ("seed", "head", "err_mm", "winner")}
            for r in rows
            if r["err_mm"] > hit_mm
        ],
        "worst": {k: worst[k] for k in ("seed", "head", "err_mm")},
        "err_mm_median": round(float(np.median(err[np.isfinite(err)])), 1)
        if np.isfinite(err).any()
        else None,
        "ms_median": round(float(np.median(ms)), 2),
        "ms_p95": round(float(np.percentile(ms, 95)), 2),
        "ms_max": round(float(ms.max()), 2),
        "cpu_ms_median": round(float(np.median(cpu)), 2),
        "cpu_ms_p95": round(float(np.percentile(cpu, 95)), 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0:200", help="first:last (half-open)")
    ap.add_argument("--profiles", default=",".join(PROFILES))
    ap.add_argument("--hit-mm", type=float, default=40.0)
    ap.add_argument("--cache", default=None, help="directory for rendered frames")
    ap.add_argument("--legacy", default=None, help="git revision of the localiser to run")
    ap.add_argument("--verbose", action="store_true", help="print each miss's log line")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a LocaliseSettings field (an ablation), e.g. ring_side_below=0",
    )
    args = ap.parse_args()
    a, b = (int(x) for x in args.seeds.split(":"))
    settings = None
    if args.set:
        from dataclasses import replace

        from tmsbot.services.head_tracker.localise import LocaliseSettings

        changes = {k: json.loads(v) for k, v in (kv.split("=", 1) for kv in args.set)}
        settings = replace(LocaliseSettings(), **changes)

    if args.legacy:
        localise_head = legacy_localiser(args.legacy)
    else:
        from tmsbot.services.head_tracker.localise import localise_head

    out: dict = {
        "bench": "localise_clinic",
        "localiser": args.legacy or "working tree",
        "seeds": [a, b],
        "held_out_from": HELD_OUT_FROM,
        "hit_mm": args.hit_mm,
        "settings": dict(kv.split("=", 1) for kv in args.set),
    }
    render_s = []
    for profile in args.profiles.split(","):
        rows = []
        for seed in range(a, b):
            t0 = time.perf_counter()
            depth, k4, centre, head = render(seed, profile, args.cache)
            render_s.append(time.perf_counter() - t0)
            t0, c0 = time.perf_counter(), time.thread_time()
            box = localise_head(depth, *k4, settings)
            ms = (time.perf_counter() - t0) * 1e3
            cpu_ms = (time.thread_time() - c0) * 1e3
            err = (
                float("inf")
                if box is None
                else float(np.linalg.norm(box.centre_cam(*k4) - centre) * 1e3)
            )
            winner = getattr(box, "winner", None) if box is not None else None
            rows.append(
                {
                    "seed": seed,
                    "head": head,
                    "err_mm": round(err, 1),
                    "ms": ms,
                    "cpu_ms": cpu_ms,
                    "winner": winner,
                }
            )
            if args.verbose and err > args.hit_mm and hasattr(box, "log_line"):
                print(f"# {profile} seed={seed} err_mm={err:.0f} {box.log_line()}", flush=True)
            elif args.verbose and err > args.hit_mm:
                print(f"# {profile} seed={seed} err_mm={err:.0f} box=None", flush=True)
        out[profile] = {
            "tuned": summarise([r for r in rows if r["seed"] < HELD_OUT_FROM], args.hit_mm),
            "held_out": summarise([r for r in rows if r["seed"] >= HELD_OUT_FROM], args.hit_mm),
            "all": summarise(rows, args.hit_mm),
        }
    out["render_s_median"] = round(float(np.median(render_s)), 3)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
