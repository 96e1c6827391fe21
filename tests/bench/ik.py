"""Benchmark: closed-form UR5 inverse kinematics vs PyBullet's numerical IK; prints one JSON object.

Both solvers get the same goals and the same starts: every joint of the true configuration moved
by ``+-start_rad`` (random sign, one draw per pose shared by both), one row set per start in
``--starts-rad`` (0.05 rad: a servo step away; 0.5 rad: a far start). Per start:

- ours: ``tmsbot.robot.nearest`` (all 8 solutions + the one nearest the start) time per solve, and
  the share of poses whose chosen solution reaches the goal within 0.1 mm (and 0.1 deg);
- PyBullet ``calculateInverseKinematics`` on example-robot-data's ``ur5_robot.urdf`` (tool0
  link), the arm reset to the start before each solve, compared in the URDF base frame via
  ``T_urdfbase_dhbase`` / ``T_dhflange_tool0``: once with PyBullet's defaults (20 iterations,
  its default damping) and once set to converge where it can (``--peer-iterations`` iterations,
  joint damping 1e-6, residual threshold 1e-10: with the default damping of 0.1 each step is
  so short that even 1000 iterations leave a third of far starts short of 0.1 mm).

Also, from the 0.05 rad start only (they do not depend on it): ours in batch (time per pose over
``--poses`` goals) and exactness (every solution pushed back through forward kinematics).
Timings are medians on a shared machine: expect 10-20 % run to run.

Run: ``python tests/bench/ik.py [--poses 10000] [--peer-poses 500] [--starts-rad 0.05 0.5]``.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import statistics
import sysconfig
import time

import numpy as np

from tmsbot import robot as kin
from tmsbot.schemas.geometry import pose_error

WITHIN_M = 1e-4
WITHIN_RAD = math.radians(0.1)


def _urdf_path() -> pathlib.Path:
    share = pathlib.Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix/share/example-robot-data"
    return share / "robots/ur_description/urdf/ur5_robot.urdf"


def starts_from(Q: np.ndarray, start_rad: float, rng: np.random.Generator) -> np.ndarray:
    """Start configurations (n, 6), rad: every joint of ``Q`` (n, 6) moved by +-``start_rad``."""
    return Q + start_rad * rng.choice([-1.0, 1.0], Q.shape)


def _accuracy(pos_err_m: np.ndarray, rot_err_rad: np.ndarray, same_q: np.ndarray) -> dict:
    """Shares of poses within 0.1 mm (and 0.1 deg) and median errors; failures count as misses."""
    ok_pos = pos_err_m < WITHIN_M
    return {
        "fraction_within_0.1mm": float(ok_pos.mean()),
        "fraction_within_0.1mm_and_0.1deg": float((ok_pos & (rot_err_rad < WITHIN_RAD)).mean()),
        "fraction_true_q_returned": float(same_q.mean()),
        "median_pos_err_mm": float(np.median(pos_err_m) * 1e3),
        "median_rot_err_deg": float(np.degrees(np.median(rot_err_rad))),
    }


def bench_ours_from(Q: np.ndarray, T: np.ndarray, start: np.ndarray) -> dict:
    """``robot.nearest`` from ``start`` (n, 6) rad to goals ``T`` (n, 4, 4): time, accuracy."""
    for i in range(min(len(Q), 200)):  # warm up
        kin.nearest(T[i], start[i])
    times_ns, pos_err, rot_err, same_q = [], [], [], []
    for Tg, q0, q_true in zip(T, start, Q, strict=True):
        t0 = time.perf_counter_ns()
        q = kin.nearest(Tg, q0)
        times_ns.append(time.perf_counter_ns() - t0)
        if q is None:
            pos_err.append(math.inf)
            rot_err.append(math.inf)
            same_q.append(False)
            continue
        d, a = pose_error(kin.forward(q), Tg)
        pos_err.append(d)
        rot_err.append(a)
        same_q.append(bool(np.abs(kin.wrap_angle(q - q_true)).max() < 1e-6))
    return {
        "solver": "tmsbot robot.nearest (closed form, all 8 + nearest)",
        "poses": len(Q),
        "median_us_per_solve": statistics.median(times_ns) / 1e3,
        "p99_us_per_solve": float(np.percentile(times_ns, 99)) / 1e3,
        **_accuracy(np.array(pos_err), np.array(rot_err), np.array(same_q)),
    }


def bench_ours_batch(Q: np.ndarray, T: np.ndarray, start: np.ndarray) -> dict:
    """Batch time per pose and exactness of every solution of goals ``T`` (n, 4, 4)."""
    n = len(Q)
    m = min(n, 3000)
    inverse_ns = []
    for i in range(m):
        t0 = time.perf_counter_ns()
        kin.inverse(T[i])
        inverse_ns.append(time.perf_counter_ns() - t0)
    batch_s, nbatch_s = [], []
    for _ in range(5):
        t0 = time.perf_counter()
        S, valid = kin.inverse_batch(T)
        t1 = time.perf_counter()
        qn, found = kin.nearest_batch(T, start)
        t2 = time.perf_counter()
        batch_s.append(t1 - t0)
        nbatch_s.append(t2 - t1)

    # Exactness: every returned solution through forward kinematics, and the true q among them.
    Tb = kin.forward_batch(np.where(valid[..., None], S, 0.0).reshape(-1, 6))
    Tb = Tb.reshape(n, 8, 4, 4)
    goal = np.broadcast_to(T[:, None], Tb.shape)
    pos_err = np.abs(Tb[..., :3, 3] - goal[..., :3, 3]).max(axis=-1)[valid]
    rot_err = np.abs(Tb[..., :3, :3] - goal[..., :3, :3]).max(axis=(-1, -2))[valid]
    dq = np.abs(kin.wrap_angle(S - Q[:, None, :])).max(axis=2)
    contains = np.nanmin(dq, axis=1) < 1e-8
    exact = (pos_err < 1e-9) & (rot_err < 1e-9)
    near_err = np.abs(kin.forward_batch(qn[found])[:, :3, 3] - T[found, :3, 3]).max()
    return {
        "single_inverse_all8_median_us": statistics.median(inverse_ns) / 1e3,
        "batch_inverse_us_per_pose": min(batch_s) / n * 1e6,
        "batch_inverse_plus_nearest_us_per_pose": (min(batch_s) + min(nbatch_s)) / n * 1e6,
        "poses": n,
        "solutions_per_pose_mean": float(valid.sum(axis=1).mean()),
        "poses_with_8_solutions": float((valid.sum(axis=1) == 8).mean()),
        "max_round_trip_pos_err_m": float(pos_err.max()),
        "max_round_trip_rot_err": float(rot_err.max()),
        "fraction_solutions_exact_1e-9": float(exact.mean()),
        "fraction_true_q_recovered": float(contains.mean()),
        "nearest_found_fraction": float(found.mean()),
        "nearest_max_pos_err_m": float(near_err),
    }


def bench_pybullet(Q: np.ndarray, T: np.ndarray, start: np.ndarray, **ik_kw) -> dict:
    """PyBullet's IK from ``start`` (n, 6) rad to DH goals ``T`` (n, 4, 4): time, accuracy.

    ``ik_kw`` goes to ``calculateInverseKinematics`` as is (iterations, damping, threshold).
    """
    import pybullet as pb
    from scipy.spatial.transform import Rotation

    cid = pb.connect(pb.DIRECT)
    try:
        flags = pb.URDF_IGNORE_VISUAL_SHAPES | pb.URDF_IGNORE_COLLISION_SHAPES
        body = pb.loadURDF(str(_urdf_path()), useFixedBase=True, flags=flags, physicsClientId=cid)
        movable, tool0 = [], None
        for j in range(pb.getNumJoints(body, physicsClientId=cid)):
            info = pb.getJointInfo(body, j, physicsClientId=cid)
            if info[2] != pb.JOINT_FIXED:
                movable.append(j)
            if info[12].decode() == "tool0":
                tool0 = j
        T_urdf = kin.T_urdfbase_dhbase @ T @ kin.T_dhflange_tool0
        quats = Rotation.from_matrix(T_urdf[:, :3, :3]).as_quat()  # xyzw
        times, pos_err, rot_err, same_q = [], [], [], []
        for q_true, q0, Tg, quat in zip(Q, start, T_urdf, quats, strict=True):
            for j, v in zip(movable, q0, strict=True):
                pb.resetJointState(body, j, v, physicsClientId=cid)
            t0 = time.perf_counter_ns()
            sol = pb.calculateInverseKinematics(
                body, tool0, Tg[:3, 3].tolist(), quat.tolist(), physicsClientId=cid, **ik_kw
            )
            times.append(time.perf_counter_ns() - t0)
            for j, v in zip(movable, sol, strict=True):
                pb.resetJointState(body, j, v, physicsClientId=cid)
            st = pb.getLinkState(body, tool0, computeForwardKinematics=True, physicsClientId=cid)
            T_got = np.eye(4)
            T_got[:3, :3] = np.reshape(pb.getMatrixFromQuaternion(st[5]), (3, 3))
            T_got[:3, 3] = st[4]
            d, a = pose_error(T_got, Tg)
            pos_err.append(d)
            rot_err.append(a)
            same_q.append(bool(np.abs(kin.wrap_angle(np.array(sol) - q_true)).max() < 1e-3))
    finally:
        pb.disconnect(cid)
    settings = {k: (v[0] if isinstance(v, list) else v) for k, v in ik_kw.items()}
    return {
        "solver": "pybullet calculateInverseKinematics",
        "settings": settings or "defaults (20 iterations)",
        "poses": len(Q),
        "median_us_per_solve": statistics.median(times) / 1e3,
        "p99_us_per_solve": float(np.percentile(times, 99)) / 1e3,
        **_accuracy(np.array(pos_err), np.array(rot_err), np.array(same_q)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=10_000)
    ap.add_argument("--peer-poses", type=int, default=500)
    ap.add_argument("--peer-iterations", type=int, default=1000)
    ap.add_argument("--starts-rad", type=float, nargs="+", default=[0.05, 0.5])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    Q = rng.uniform(-math.pi, math.pi, (args.poses, 6))
    T = kin.forward_batch(Q)
    k = min(args.peer_poses, args.poses)
    converge = {
        "maxNumIterations": args.peer_iterations,
        "residualThreshold": 1e-10,
        "jointDamping": [1e-6] * 6,
    }
    rows = []
    for i, start_rad in enumerate(args.starts_rad):
        start = starts_from(Q, start_rad, np.random.default_rng(args.seed + 1 + i))
        rows.append(
            {
                "start_rad": start_rad,
                "ours": bench_ours_from(Q[:k], T[:k], start[:k]),
                "pybullet_defaults": bench_pybullet(Q[:k], T[:k], start[:k]),
                "pybullet_converged": bench_pybullet(Q[:k], T[:k], start[:k], **converge),
            }
        )
    batch = bench_ours_batch(Q, T, starts_from(Q, 0.05, np.random.default_rng(args.seed + 1)))
    single = rows[0]["ours"]["median_us_per_solve"]
    out = {
        "bench": "ik",
        "model": "ur5",
        "within": {"pos_mm": WITHIN_M * 1e3, "rot_deg": math.degrees(WITHIN_RAD)},
        "by_start": rows,
        "ours_batch": batch,
        "targets": {
            "single_nearest_median_us": 50.0,
            "batch_inverse_us_per_pose": 2.0,
            "fraction_solutions_exact_1e-9": 1.0,
        },
        "met": {
            "single": single <= 50.0,
            "batch": batch["batch_inverse_us_per_pose"] <= 2.0,
            "exact": batch["fraction_solutions_exact_1e-9"] == 1.0,
        },
        "frames": {
            "T_urdfbase_dhbase": kin.T_urdfbase_dhbase.tolist(),
            "T_dhflange_tool0": kin.T_dhflange_tool0.tolist(),
        },
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
