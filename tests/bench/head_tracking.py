"""Benchmark matrix: head tracker vs its peers, every head x noise profile x motion profile.

Every method sees the same rendered frames (rendered first, then replayed to each method):

- ``ours``: ``HeadTracker`` as the service runs it (projective ICP, fused reference);
- ``ours_open3d``: the same tracker with its open3d back end (``register.backend="open3d"``);
- ``naive_o3d``: open3d point-to-plane ICP of each cropped frame to OUR initial multi-frame
  reference (the same averaged frames, points and normals), warm-started from its last pose;
- ``kiss_icp``: KISS-ICP's pipeline (frame-to-map, adaptive threshold, voxel map) seeded with
  the same reference cloud as its first frame, then every cropped frame, no deskew (an empty
  timestamps array); its map is its own multi-frame model.

Errors are motion relative to the first tracked frame against the simulator's truth
(``recorder.evaluate.head_offset`` at that frame, then ``tracking_error``), over the same
frames for every method (from the frame ours finished its reference to the end); the
``fit_*`` figures fit the offset over the whole run (``fit_head_offset``) instead. LOST frames
while the head is in view are counted (a peer never reports LOST; its frames all count).

Heads, noise and motion come from the simulator: its head library (``tmsbot.sim.head_library``,
face motion ``talk`` moves jaw and cheeks, the truth is the skull's pose), its Kinect v2 sensor
profiles (``tmsbot.sim.kinect_noise``, with their scene hints: distance, head yaw, hair) and
its motion profiles. Some heads and seeds are held out: the tracker was tuned on the ``tuned``
split only (the first ``TUNED_HEADS`` heads, seed ``TUNED_SEED``).

Usage: ``python tests/bench/head_tracking.py [--quick] [--methods ours,naive_o3d,...]``;
``--quick`` runs a subsample (a tuned and a held-out head, every noise, the 12 deg turn and
talking). ``--scene clinic`` seats every head in the simulator's clinic (torso, neck, chair,
headrest, room; see ``render``) with the same head motion in the camera, ``--scene
clinic,empty`` runs both on the same rows (each row names its ``scene``). Prints one JSON
object.
``--ablate HEAD`` runs instead a profile's ablation (``--ablate-profile``, default nominal;
a held-out head takes the held-out seed): each noise effect off in turn (``no_*``), each alone
on an exact sensor (``only_*``, ``only_correlated_field``), ``all_off``; every motion
named by ``--motions`` (default the turn, the nod and smooth random motion), the matrix's seeds;
each error split into bias (0.5 s moving average) and jitter (the rest), see ``bias_jitter``;
``--methods`` may add ``exact_ref`` there (``exact_reference``: a registration to a reference
without any sensor error). ``--field-floor`` prints instead the floor the correlated depth
field sets on any head-only tracker's translation error (``field_floor``).
``--depth-correction sim`` applies a per-device depth correction to every frame before any
method sees it (every method gets the same corrected depth): for each noise profile one is
fitted in a separate calibration scene (``tmsbot.sim.depth_calibration``: a flat
board at 0.55-1.65 m, no head, seed ``depth_calibration.DEFAULT_SEED``, none of the bench's heads or
seeds), then applied by the camera service's own function (``camera.node.correct_frame``'s
lookup table). ``--depth-correction nominal=FILE,harsh=FILE`` uses fitted files instead;
profiles without one are left uncorrected; ``oracle`` uses the simulator's own wiggling curve
(the bound a perfect calibration would reach). ``--save-depth-correction DIR`` keeps the fits.
Timing: per-frame wall and thread CPU time of the method's call (ours: the whole ``update``;
on a shared machine the CPU time is the honest one), and the process's CPU time over wall
time while a method ran (``cores_used``: <= 1 means it ran on one core at most).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

_OMP_GIVEN = os.environ.get("OMP_NUM_THREADS")
os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core for every method

import numpy as np  # noqa: E402

from tmsbot.schemas.geometry import invert  # noqa: E402
from tmsbot.services.head_tracker.register import RegisterSettings  # noqa: E402
from tmsbot.services.head_tracker.tracker import TRACKING, HeadTracker, TrackerSettings  # noqa: E402
from tmsbot.services.recorder.evaluate import (  # noqa: E402
    fit_head_offset,
    head_offset,
    tracking_error,
)
from tmsbot.sim.kinect import DepthRenderer, Intrinsics  # noqa: E402
from tmsbot.sim.motion import make_profile  # noqa: E402

K = Intrinsics()
R_CAM_FACING = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
HOLD = 10  # still frames before the motion starts (the reference needs 8)
FPS = 30.0
TARGETS = {
    "nominal": {"rms_mm": 0.2, "rms_deg": 0.15},
    "harsh": {"rms_mm": 0.4, "rms_deg": 0.3},
    "median_ms": 5.0,
}
TUNED_HEADS = 2  # the first heads of the library are the tuned split; the rest are held out
TUNED_SEED, HELD_OUT_SEED = 1, 2


# ------------------------------------------------------------------------- scene content
def heads() -> tuple[str, list[tuple[str, object]]]:
    """(source, [(name, HeadShape)]): the simulator's head library, tuned heads first."""
    from tmsbot.sim.head_library import HEAD_NAMES, head_shape

    return "tmsbot.sim.head_library", [(n, head_shape(n)) for n in HEAD_NAMES]


def noise_profiles() -> tuple[str, dict[str, object]]:
    """(source, {name: SensorProfile}); each carries its scene hints (distance, yaw, hair)."""
    from tmsbot.sim.kinect_noise import PROFILE_NAMES, sensor_profile

    return "tmsbot.sim.kinect_noise", {n: sensor_profile(n) for n in PROFILE_NAMES}


def motions() -> dict[str, tuple[object, str, int]]:
    """{name: (rigid profile, face motion, frames)}: the 12 deg turn and 8 deg nod within a
    second, the sim's sudden turns and smooth random motion, and talking on smooth motion."""
    smooth = make_profile(
        "random_smooth", seed=3, translation_m=0.03, rotation_rad=float(np.radians(20))
    )
    return {
        "turn_12deg": (make_profile("turn_12deg"), "none", 120),
        "nod_8deg": (make_profile("nod_8deg"), "none", 120),
        "sudden_turns": (make_profile("sudden_turns"), "none", 130),
        "random_smooth": (smooth, "none", 130),
        "random_smooth_talk": (smooth, "talk", 130),
    }


def render(head, profile_s, motion, face, n, seed, scene="empty"):
    """[(stamp_ns, depth_mm (H, W) uint16, T_cam_head_true (4, 4) of the skull)] at 30 Hz.

    The sensor profile's scene hints are applied: head distance, head yaw, hair or none.
    ``scene="clinic"``: the same head, the same motion in the camera, seated in the
    simulator's clinic (``sim.clinic_rig.ClinicRig``, layout ``seed``; torso, neck, chair and
    headrest, walls, cabinet, cart), the camera placed so that the head's pose in it is the
    empty scene's, and frames as the simulator's clinic sends them (the view within 0.15 m of
    the head cast each frame, the room around it from the first 8 whole frames).
    """
    from scipy.spatial.transform import Rotation

    if not profile_s.hair:
        head = head.with_hair(0.0)
    T0 = np.eye(4)
    yaw = Rotation.from_euler("z", profile_s.head_yaw_deg, degrees=True).as_matrix()
    T0[:3, :3] = R_CAM_FACING @ yaw
    T0[:3, 3] = [0.02, -0.03, profile_s.head_distance_m]
    if scene == "clinic":
        return _render_clinic(head, profile_s, motion, face, n, seed, T0)
    r = DepthRenderer(K, profile_s, seed=seed)
    r.add_mesh(
        "head", head.vertices, head.triangles, ir_absorbing=head.ir_absorbing,
        deformable=head.deformable if face != "none" else None,
    )  # fmt: skip
    out = []
    for k in range(n):
        t_s = max(0.0, (k - HOLD) / FPS)
        if face != "none":
            r.set_vertices("head", head.face_vertices(face, t_s))
        T = T0 @ motion.pose(t_s)
        r.set_pose("head", T)
        out.append((int(k * 1e9 / FPS), r.render(np.eye(4), with_truth=False).depth_mm, T))
    return out


def _render_clinic(head, profile_s, motion, face, n, seed, T_cam_head0):
    """:func:`render` in the clinic (see there)."""
    from tmsbot.sim.clinic_rig import ClinicRig
    from tmsbot.sim.world import T_BASE_HEAD0, view_box

    T_world_cam = T_BASE_HEAD0 @ invert(T_cam_head0)
    rig = ClinicRig(
        seed, head, profile_s, T_world_cam=T_world_cam, intrinsics=K, deformable=face != "none"
    )
    radius = float(np.linalg.norm(rig.head_vertices, axis=1).max()) + 0.15
    rig.renderer.clip = view_box(K, T_cam_head0[:3, 3], radius)
    rig.renderer.outside_clip_frames = 8
    out = []
    for k in range(n):
        t_s = max(0.0, (k - HOLD) / FPS)
        if face != "none":
            rig.renderer.set_vertices("head", head.face_vertices(face, t_s))
        f = rig.frame(k / FPS, rig.T_world_head0 @ motion.pose(t_s))
        out.append((int(k * 1e9 / FPS), f.depth_mm, f.T_cam_head))
    return out


# ------------------------------------------------------------------------- methods
def depth_corrections(spec: str, noises: dict, save_dir: str = "") -> tuple[dict, dict]:
    """({profile: DepthCorrection}, {profile: report}) for ``--depth-correction``.

    ``spec`` "sim": fitted per profile (those with wiggling) in the separate calibration
    scene; "oracle": the profile's own wiggling curve (an upper bound of what a correction
    can give; not a calibration); "name=FILE,...": read from files.
    """
    from tmsbot.services.calibrator import depth_correction as dc
    from tmsbot.services.common import depth_correction as correction_file

    out, reports = {}, {}
    if spec == "oracle":  # the simulator's own wiggling curve: what a perfect fit would give
        for name, prof_s in noises.items():
            if prof_s.wiggle_amplitude_m == 0.0:
                continue
            z = np.linspace(0.5, 1.8, 20001)
            corr = dc.fit_depth_correction(
                z + prof_s.wiggle_m(z), z, f"oracle-{name}", knot_spacing_m=0.02,
                z_range_m=(0.5, 1.8), source="the simulator's wiggle_m (oracle)",
            )  # fmt: skip
            out[name] = corr
            reports[name] = {"oracle": True, "fit": corr.fit, "range_m": [0.5, 1.8]}
        return out, reports
    if spec == "sim":
        from tmsbot.sim.depth_calibration import calibrate_depth_sim

        for name, prof_s in noises.items():
            if prof_s.wiggle_amplitude_m == 0.0:
                continue
            corr, rep = calibrate_depth_sim(prof_s, camera_id=f"sim-kinect-v2-{name}")
            out[name] = corr
            reports[name] = {"fit": corr.fit, "range_m": [corr.z_min_m, corr.z_max_m]} | rep
            if save_dir:
                correction_file.save(os.path.join(save_dir, f"depth_correction_{name}.json"), corr)
    else:
        for item in spec.split(","):
            name, path = item.split("=", 1)
            corr = correction_file.load(path)
            out[name] = corr
            reports[name] = {"file": path, "fit": corr.fit, "range_m": [corr.z_min_m, corr.z_max_m]}
    return out, reports


def corrected(frames, correction):
    """The frames with their depth corrected as the camera service does it, and the time the
    correction took a frame (ms, wall)."""
    from tmsbot.schemas import DepthFrame, Header
    from tmsbot.services.camera.node import correct_frame

    out, ms = [], []
    for stamp, depth, T in frames:
        t0 = time.perf_counter()
        f = DepthFrame.from_array(Header(stamp_ns=stamp, seq=0, frame_id="cam"), depth)
        d = correct_frame(f, correction).to_array()
        ms.append((time.perf_counter() - t0) * 1e3)
        out.append((stamp, np.array(d), T))
    return out, ms


def run_ours(frames, backend="projective"):
    """(tracker, [T_cam_head or None per frame], [ms per frame], cpu/wall)."""
    s = TrackerSettings(register=RegisterSettings(backend=backend))
    tracker = HeadTracker(K, s)
    poses, ms = [], []
    w0, c0 = time.perf_counter(), time.process_time()
    for stamp, depth, _ in frames:
        t0, c1 = time.perf_counter(), time.thread_time()
        res = tracker.update(depth, stamp)
        ms.append(((time.perf_counter() - t0) * 1e3, (time.thread_time() - c1) * 1e3))
        poses.append(res.T_cam_head if res.state == TRACKING else None)
    return tracker, poses, ms, (time.process_time() - c0) / (time.perf_counter() - w0)


def _crop(tracker, depth, T_cam_head):
    return tracker._cloud_near(
        depth, T_cam_head[:3, 3], tracker.reference.radius_m + tracker.s.crop_margin_m
    ).astype(np.float64)


def run_naive_o3d(frames, tracker, k0):
    """open3d point-to-plane ICP of each frame to our initial multi-frame reference."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    ref = tracker.reference
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ref.points_head))
    target.normals = o3d.utility.Vector3dVector(ref.normals_head)
    T_cam_head = ref.T_cam_head0.copy()
    poses, ms = [None] * k0, []
    w0, c0 = time.perf_counter(), time.process_time()
    for _, depth, _ in frames[k0:]:
        t0, c1 = time.perf_counter(), time.thread_time()
        p = _crop(tracker, depth, T_cam_head)
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        res = reg.registration_icp(
            src, target, 0.01, invert(T_cam_head), reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(1e-6, 1e-6, 30),
        )  # fmt: skip
        T_cam_head = invert(np.asarray(res.transformation))
        ms.append(((time.perf_counter() - t0) * 1e3, (time.thread_time() - c1) * 1e3))
        poses.append(T_cam_head.copy())
    return poses, ms, (time.process_time() - c0) / (time.perf_counter() - w0)


def run_kiss_icp(frames, tracker, k0):
    """KISS-ICP seeded with our reference cloud (camera frame at reference time)."""
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.data.deskew = False
    cfg.data.max_range = 3.0
    cfg.data.min_range = 0.0
    cfg.mapping.voxel_size = 0.004  # a head's scale, not a street's (1-4 mm tried: all alike)
    cfg.adaptive_threshold.initial_threshold = 0.01
    cfg.adaptive_threshold.min_motion_th = 0.0005
    cfg.registration.max_num_threads = 1
    ref = tracker.reference
    T0 = ref.T_cam_head0
    kiss = KissICP(cfg)
    empty = np.zeros(0)
    kiss.register_frame(ref.points_head + T0[:3, 3], empty)  # map frame = camera at reference
    T_cam_head = T0.copy()
    poses, ms = [None] * k0, []
    w0, c0 = time.perf_counter(), time.process_time()
    for _, depth, _ in frames[k0:]:
        t0, c1 = time.perf_counter(), time.thread_time()
        p = _crop(tracker, depth, T_cam_head)
        kiss.register_frame(p, empty)
        T_cam_head = invert(kiss.last_pose) @ T0
        ms.append(((time.perf_counter() - t0) * 1e3, (time.thread_time() - c1) * 1e3))
        poses.append(T_cam_head.copy())
    return poses, ms, (time.process_time() - c0) / (time.perf_counter() - w0)


# ------------------------------------------------------------------------- scoring
def score(poses, frames, k0) -> dict:
    """Errors from frame k0 on: first-tracked-frame offset and whole-run fitted offset."""
    truth = [f[2] for f in frames[k0:]]
    est = poses[k0:]
    lost = sum(p is None for p in est)
    pairs = [(e, t) for e, t in zip(est, truth, strict=True) if e is not None]
    if len(pairs) < 2 or est[0] is None:
        return {"lost_frames": lost, "rms_mm": None, "rms_deg": None}
    E, T = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    mm, deg = tracking_error(E, T, head_offset(E[0], T[0]))
    fmm, fdeg = tracking_error(E, T, fit_head_offset(E, T))
    r = lambda x: round(float(x), 4)  # noqa: E731
    return {
        "rms_mm": r(np.sqrt(np.mean(mm**2))),
        "rms_deg": r(np.sqrt(np.mean(deg**2))),
        "max_mm": r(mm.max()),
        "max_deg": r(deg.max()),
        "fit_rms_mm": r(np.sqrt(np.mean(fmm**2))),
        "fit_rms_deg": r(np.sqrt(np.mean(fdeg**2))),
        "lost_frames": lost,
    }


def bias_jitter(poses, frames, k0, window: int = 15) -> dict | None:
    """Split the error into bias (slowly varying) and jitter (frame to frame).

    The per-frame error of ``inv(T_true @ X) @ T_est`` (X: the first tracked frame's offset),
    as a translation (mm, camera axes) and a rotation vector (deg), is smoothed by a centred
    moving average over ``window`` frames (0.5 s at 30 Hz): the smoothed part is the bias,
    what is left the jitter. Returns RMS norms of each (``rms^2 = bias^2 + jitter^2`` up to
    their small cross term), or None when a frame was lost.
    """
    from scipy.ndimage import uniform_filter1d
    from scipy.spatial.transform import Rotation

    est, truth = poses[k0:], [f[2] for f in frames[k0:]]
    if any(p is None for p in est) or len(est) < window:
        return None
    E, T = np.array(est), np.array(truth)
    P = T @ head_offset(E[0], T[0])
    e_mm = (E[:, :3, 3] - P[:, :3, 3]) * 1e3
    R = np.swapaxes(P[:, :3, :3], -1, -2) @ E[:, :3, :3]
    e_deg = np.degrees(Rotation.from_matrix(R).as_rotvec())
    out = {}
    for name, e in (("mm", e_mm), ("deg", e_deg)):
        b = uniform_filter1d(e, window, axis=0, mode="nearest")
        j = e - b
        rms = lambda x: round(float(np.sqrt(np.mean(np.sum(x * x, axis=1)))), 4)  # noqa: E731
        out[f"rms_{name}"] = rms(e)
        out[f"bias_{name}"] = rms(b)
        out[f"jitter_{name}"] = rms(j)
    return out


#: Ablation variants of a profile: each effect off in turn (leave one out), each effect alone
#: on an exact sensor (only one), and the two ends.
def ablation_variants(base) -> dict[str, object]:
    """{name: SensorProfile} derived from ``base`` (a named profile); see ``--ablate``.

    ``only_correlated_field`` keeps the profile's correlated depth field at its own amplitude
    (``sqrt(correlated_fraction)`` times the axial sigma, the same field as in ``base``) and
    nothing else: no white noise, lateral noise, flying pixels, wiggling or holes.
    """
    off = {
        "axial": {"axial_scale": 0.0},
        "lateral": {"lateral_px": 0.0},
        "flying_pixels": {"flying_pixel_prob": 0.0, "edge_drop_prob": 0.0},
        "wiggling": {"wiggle_amplitude_m": 0.0},
        "correlated_field": {"correlated_fraction": 0.0},
        # The field still there but new every frame (white in time, smooth in space).
        "temporal_correlation": {"field_time_constant_s": 1e-9},
        "holes": {"hair_hole_prob": 0.0, "dropout_prob": 0.0},
    }
    ideal_part = {
        "axial_scale": 0.0, "lateral_px": 0.0, "flying_pixel_prob": 0.0, "edge_drop_prob": 0.0,
        "wiggle_amplitude_m": 0.0, "hair_hole_prob": 0.0, "dropout_prob": 0.0,
        "max_incidence_deg": 90.0,
    }  # fmt: skip
    out = {base.name: base}
    for k, v in off.items():
        out[f"no_{k}"] = base.with_(name=f"no_{k}", **v)
    for k in ("axial", "lateral", "flying_pixels", "wiggling", "holes"):
        alone = {key: val for key, val in ideal_part.items() if key not in off[k]}
        if k == "axial":  # the field is part of the axial noise
            alone.pop("axial_scale", None)
        out[f"only_{k}"] = base.with_(name=f"only_{k}", **alone)
    # What a perfect depth correction leaves, without the field too.
    out["no_wiggling_no_correlated_field"] = base.with_(
        name="no_wiggling_no_correlated_field", wiggle_amplitude_m=0.0, correlated_fraction=0.0
    )
    field = ideal_part | {
        "axial_scale": base.axial_scale * float(np.sqrt(base.correlated_fraction)),
        "correlated_fraction": 1.0,
    }
    out["only_correlated_field"] = base.with_(name="only_correlated_field", **field)
    out["all_off"] = base.with_(name="all_off", **ideal_part)
    return out


def exact_reference(exact_frames):
    """Our tracker after building its reference from frames without any sensor error
    (``exact_frames``: the same head, motion and face rendered with the profile's
    ``all_off`` variant, its scene hints kept, 1 mm quantisation only), or None when it never
    tracked. ``exact_ref`` registers each noisy frame to it with open3d point-to-plane ICP
    (:func:`run_naive_o3d`, cropped as ours crops, warm-started from its last pose): the floor
    of a rigid registration whose model is exact; what it still misses is the live frames'
    own error, not the model's."""
    tracker, poses, _, _ = run_ours(exact_frames)
    return tracker if any(p is not None for p in poses) else None


def run_ablation(head_name, motion_names, methods, window=15, profile="nominal", only=()) -> dict:
    """Ablation of a noise profile on one head: every variant x motion, ours (and peers).

    ``methods`` may hold ``ours_open3d``, ``naive_o3d`` and ``exact_ref``
    (:func:`exact_reference`, built once a motion) besides ours; ``only`` names the variants
    to run (default every one).
    """
    from tmsbot.sim.head_library import HEAD_NAMES, head_shape

    head = head_shape(head_name)
    split = "tuned" if head_name in HEAD_NAMES[:TUNED_HEADS] else "held_out"
    seed = TUNED_SEED if split == "tuned" else HELD_OUT_SEED
    base = noise_profiles()[1][profile]
    variants = ablation_variants(base)
    # The same scene without any sensor error (1 mm quantisation only), for exact_ref.
    exact = variants["all_off"].with_(name="exact")
    if only:
        variants = {k: v for k, v in variants.items() if k in only}
    all_motions = motions()
    # The matrix's seed for each motion (its index among every motion), so the base
    # variant's frames are the matrix's own.
    motion_map = {k: (i, v) for i, (k, v) in enumerate(all_motions.items()) if k in motion_names}
    exact_refs: dict[str, object] = {}  # motion -> exact reference: the same for every variant
    rows = []
    for vname, prof_s in variants.items():
        for mname, (mi, (motion, face, n)) in motion_map.items():
            frames = render(head, prof_s, motion, face, n, seed * 100 + mi)
            tracker, poses, _, _ = run_ours(frames)
            k0 = next((i for i, p in enumerate(poses) if p is not None), None)
            row = {"variant": vname, "motion": mname}
            if k0 is None:
                row["ours"] = None
                rows.append(row)
                continue
            res = {"ours": poses}
            if "ours_open3d" in methods:
                res["ours_open3d"] = run_ours(frames, backend="open3d")[1]
            if "naive_o3d" in methods:
                res["naive_o3d"] = run_naive_o3d(frames, tracker, k0)[0]
            if "exact_ref" in methods:
                if mname not in exact_refs:
                    exact_frames = render(head, exact, motion, face, n, seed * 100 + mi)
                    exact_refs[mname] = exact_reference(exact_frames)
                ref = exact_refs[mname]
                res["exact_ref"] = None if ref is None else run_naive_o3d(frames, ref, k0)[0]
            for m, p in res.items():
                row[m] = (
                    None
                    if p is None
                    else bias_jitter(p, frames, k0, window) or score(p, frames, k0)
                )
            rows.append(row)
    mean = {}
    for m in ["ours", *[x for x in methods if x in ("ours_open3d", "naive_o3d", "exact_ref")]]:
        mean[m] = {}
        for vname in variants:
            sel = [r[m] for r in rows if r["variant"] == vname and r.get(m) and "bias_mm" in r[m]]
            if sel:
                mean[m][vname] = {
                    k: round(float(np.sqrt(np.mean([s[k] ** 2 for s in sel]))), 4) for k in sel[0]
                }
    return {
        "bench": "head_tracking_ablation",
        "head": head_name,
        "profile": profile,
        "split": split,
        "seed": seed,
        "motions": list(motion_map),
        "bias_window_frames": window,
        "variants": {k: v.__dict__ for k, v in variants.items()},
        "rms_over_motions": mean,
        "rows": rows,
    }


def field_floor(noise_names, trials=200) -> dict:
    """The floor the correlated depth field sets, per profile and head (``--field-floor``).

    For each head at the profile's scene (distance, yaw), its pixels and depths in a frame
    without sensor error give ``kinect_fields.field_common_mode_rms_m``: the RMS of the field's
    mean over the head relative to the reference's 8 frames, over a run as long as the
    matrix's (130 frames). That mean moves the whole head along its line of sight and no
    tracker that sees only the head's depth can tell it from motion: a floor on the
    translation error whatever the method.
    """
    from tmsbot.sim.kinect_fields import field_common_mode_rms_m

    _, noises = noise_profiles()
    _, head_list = heads()
    still = make_profile("turn_12deg")
    rows = []
    for nname in noise_names:
        prof_s = noises[nname]
        exact = ablation_variants(prof_s)["all_off"]
        for i, (hname, head) in enumerate(head_list):
            _, depth, _ = render(head, exact, still, "none", 1, 0)[0]
            vv, uu = np.nonzero(depth > 0)
            z = depth[vv, uu] * 1e-3
            r = np.sqrt(((uu - K.cx) ** 2 + (vv - K.cy) ** 2) / (K.cx**2 + K.cy**2))
            floor = field_common_mode_rms_m(prof_s, uu, vv, z, r, n_frames=130, trials=trials)
            rows.append({
                "noise": nname, "head": hname,
                "split": "tuned" if i < TUNED_HEADS else "held_out",
                "head_pixels": int(uu.size),
                "field_sigma_mm": round(float(np.median(
                    prof_s.axial_sigma_m(z, 0.0, r) * np.sqrt(prof_s.correlated_fraction)
                )) * 1e3, 3),
                "floor_rms_mm": round(floor * 1e3, 3),
                "target_rms_mm": TARGETS[nname]["rms_mm"] if nname in TARGETS else None,
            })  # fmt: skip
    return {"bench": "head_tracking_field_floor", "trials": trials, "rows": rows}


def _worst(rows, method, noise, split):
    sel = [r.get(method, {}) for r in rows if r["noise"] == noise and r["split"] == split]
    untracked = sum(s.get("rms_mm") is None for s in sel)
    sel = [s for s in sel if s.get("rms_mm") is not None] or None
    if sel is None:
        return {"rows_never_tracked": untracked} if untracked else None
    return {
        "rows_never_tracked": untracked,
        "rows": len(sel),
        "worst_rms_mm": max(s["rms_mm"] for s in sel),
        "worst_rms_deg": max(s["rms_deg"] for s in sel),
        "mean_rms_mm": round(float(np.mean([s["rms_mm"] for s in sel])), 4),
        "mean_rms_deg": round(float(np.mean([s["rms_deg"] for s in sel])), 4),
        "worst_fit_rms_mm": max(s["fit_rms_mm"] for s in sel),
        "worst_fit_rms_deg": max(s["fit_rms_deg"] for s in sel),
        "lost_frames": sum(s["lost_frames"] for s in sel),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="subsample the matrix")
    ap.add_argument("--methods", default="ours,ours_open3d,naive_o3d,kiss_icp")
    ap.add_argument("--heads", default="", help="comma-separated head names (default all)")
    ap.add_argument("--noise", default="", help="comma-separated noise profiles (default all)")
    ap.add_argument("--motions", default="", help="comma-separated motions (default all)")
    ap.add_argument("--split", default="", help="tuned or held_out only")
    ap.add_argument(
        "--scene", default="empty",
        help="empty (the head alone), clinic (seated in sim.clinic), or both: clinic,empty",
    )  # fmt: skip
    ap.add_argument(
        "--ablate", default="", metavar="HEAD",
        help="instead of the matrix: a noise profile's ablation on this (tuned) head, "
        "each effect off in turn and alone, error split into bias and jitter",
    )  # fmt: skip
    ap.add_argument(
        "--ablate-profile", default="nominal", choices=("nominal", "harsh"),
        help="the profile --ablate takes apart (default nominal)",
    )  # fmt: skip
    ap.add_argument("--variants", default="", help="--ablate: only these variants (comma list)")
    ap.add_argument(
        "--field-floor", action="store_true",
        help="instead of the matrix: the floor the correlated depth field sets on the "
        "translation error of any head-only tracker, per profile and head",
    )  # fmt: skip
    ap.add_argument(
        "--depth-correction", default="", metavar="sim|NAME=FILE,...",
        help="correct every frame's depth first (the same for every method): 'sim' fits one "
        "per noise profile in a separate calibration scene; or profile=file pairs",
    )  # fmt: skip
    ap.add_argument("--save-depth-correction", default="", metavar="DIR")
    args = ap.parse_args(argv)
    methods = args.methods.split(",")
    if args.field_floor:
        names = args.noise.split(",") if args.noise else ["nominal", "harsh"]
        json.dump(field_floor(names), sys.stdout)
        sys.stdout.write("\n")
        return
    if args.ablate:
        from tmsbot.sim.head_library import HEAD_NAMES

        if args.ablate not in HEAD_NAMES:
            ap.error(f"--ablate takes a head of the library: {HEAD_NAMES}")
        names = args.motions.split(",") if args.motions else ["turn_12deg", "nod_8deg",
                                                                "random_smooth"]  # fmt: skip
        json.dump(
            run_ablation(
                args.ablate,
                names,
                methods,
                profile=args.ablate_profile,
                only=tuple(v for v in args.variants.split(",") if v),
            ),
            sys.stdout,
        )
        sys.stdout.write("\n")
        return
    head_src, head_list = heads()
    noise_src, noises = noise_profiles()
    motion_map = motions()
    split_of = {h[0]: ("tuned" if i < TUNED_HEADS else "held_out") for i, h in enumerate(head_list)}
    if args.quick:
        head_list = [head_list[0], head_list[-1]]
        motion_map = {k: motion_map[k] for k in ("turn_12deg", "random_smooth_talk")}
    if args.heads:
        head_list = [h for h in head_list if h[0] in args.heads.split(",")]
    if args.noise:
        noises = {k: v for k, v in noises.items() if k in args.noise.split(",")}
    if args.motions:
        motion_map = {k: v for k, v in motion_map.items() if k in args.motions.split(",")}
    if args.split:
        head_list = [h for h in head_list if split_of[h[0]] == args.split]

    t_start = time.perf_counter()
    corrections, correction_reports = {}, {}
    if args.depth_correction:
        corrections, correction_reports = depth_corrections(
            args.depth_correction, noises, args.save_depth_correction
        )
    correction_ms: list[float] = []
    rows, ms, cores = [], {m: [] for m in methods}, {m: [] for m in methods}
    scenes = args.scene.split(",")
    if not set(scenes) <= {"empty", "clinic"}:
        ap.error(f"--scene takes empty, clinic or both, got {args.scene!r}")
    for (hname, head), scene in ((h, sc) for h in head_list for sc in scenes):
        split = split_of[hname]
        seed = TUNED_SEED if split == "tuned" else HELD_OUT_SEED
        for nname, prof_s in noises.items():
            for mi, (mname, (profile, face, n)) in enumerate(motion_map.items()):
                frames = render(head, prof_s, profile, face, n, seed * 100 + mi, scene)
                if nname in corrections:
                    frames, c_ms = corrected(frames, corrections[nname])
                    correction_ms.extend(c_ms)
                tracker, poses, t_ms, cpu = run_ours(frames)
                k0 = next((i for i, p in enumerate(poses) if p is not None), None)
                row = {"head": hname, "noise": nname, "motion": mname, "split": split}
                row["scene"] = scene
                row["depth_corrected"] = nname in corrections
                if k0 is None:
                    row["ours"] = {"lost_frames": n, "rms_mm": None}
                    rows.append(row)
                    continue
                row["first_tracked_frame"] = k0
                results = {"ours": (poses, t_ms[k0:], cpu)}
                if "ours_open3d" in methods:
                    _, p2, m2, c2 = run_ours(frames, backend="open3d")
                    results["ours_open3d"] = (p2, m2[k0:], c2)
                if "naive_o3d" in methods:
                    results["naive_o3d"] = run_naive_o3d(frames, tracker, k0)
                if "kiss_icp" in methods:
                    results["kiss_icp"] = run_kiss_icp(frames, tracker, k0)
                for m, (p, t, c) in results.items():
                    row[m] = score(p, frames, k0)
                    ms[m].extend(t)
                    cores[m].append(c)
                peers = [m for m in results if m != "ours" and row[m].get("rms_mm") is not None]
                o = row["ours"]
                row["ours_ahead_of_every_peer"] = o.get("rms_mm") is not None and all(
                    o["rms_mm"] < row[m]["rms_mm"] and o["rms_deg"] < row[m]["rms_deg"]
                    for m in peers
                )
                rows.append(row)

    summary = {}
    for m in methods:
        summary[m] = {
            nname: {sp: _worst(rows, m, nname, sp) for sp in ("tuned", "held_out")}
            for nname in noises
        }
        wall, cpu = (np.array([x[i] for x in ms[m]]) for i in (0, 1))
        summary[m]["median_ms"] = round(float(np.median(wall)), 3) if ms[m] else None
        summary[m]["p99_ms"] = round(float(np.percentile(wall, 99)), 3) if ms[m] else None
        summary[m]["median_cpu_ms"] = round(float(np.median(cpu)), 3) if ms[m] else None
        summary[m]["cores_used"] = round(float(np.mean(cores[m])), 2) if cores[m] else None

    def meets(noise):
        t = TARGETS.get(noise)
        sel = [r["ours"] for r in rows if r["noise"] == noise]
        if t is None or not sel:
            return None
        return all(
            s.get("rms_mm") is not None and s["rms_mm"] <= t["rms_mm"]
            and s["rms_deg"] <= t["rms_deg"] and s["lost_frames"] == 0
            for s in sel
        )  # fmt: skip

    out = {
        "bench": "head_tracking",
        "setup": {
            "heads": head_src,
            "head_names": [h[0] for h in head_list],
            "split": split_of,
            "seeds": {"tuned": TUNED_SEED, "held_out": HELD_OUT_SEED},
            "noise": noise_src,
            "noise_scene": {
                k: {"distance_m": v.head_distance_m, "yaw_deg": v.head_yaw_deg, "hair": v.hair}
                for k, v in noises.items()
            },
            "motions": list(motion_map),
            "scenes": scenes,
            "fps": FPS,
            "methods": methods,
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
            "omp_num_threads_given": _OMP_GIVEN,
            "cpu_count": os.cpu_count(),
            "quick": bool(args.quick),
            "depth_correction": args.depth_correction or None,
            "depth_correction_fits": correction_reports,
            "depth_correction_median_ms": round(float(np.median(correction_ms)), 3)
            if correction_ms
            else None,
            "wall_s": None,
        },
        "targets": TARGETS,
        "summary": summary,
        "meets_targets": {
            "nominal": meets("nominal"),
            "harsh": meets("harsh"),
            "median_ms": summary["ours"]["median_ms"] is not None
            and summary["ours"]["median_ms"] <= TARGETS["median_ms"],
            "median_cpu_ms": summary["ours"]["median_cpu_ms"] is not None
            and summary["ours"]["median_cpu_ms"] <= TARGETS["median_ms"],
            "ahead_of_every_peer_in_every_row": all(
                r.get("ours_ahead_of_every_peer", False) for r in rows
            ),
        },
        "rows": rows,
    }
    out["setup"]["wall_s"] = round(time.perf_counter() - t_start, 1)
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
