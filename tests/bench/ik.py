"""Benchmark: closed-form UR5 inverse kinematics vs PyBullet's numerical IK; prints one JSON object.

Ours: single solve (all 8 solutions + nearest pick) median time, batch time per pose for 10,000
poses, and exactness (every solution pushed back through forward kinematics). Peer: PyBullet
``calculateInverseKinematics`` on example-robot-data's ``ur5_robot.urdf`` (tool0 link), started
with every joint 0.5 rad (random sign) away from the true configuration, compared in the URDF base
frame via ``T_urdfbase_dhbase`` / ``T_dhflange_tool0``.

Run: ``python tests/bench/ik.py [--poses 10000] [--peer-poses 500]``.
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

from tmsbot.services.ik_solver import kinematics as kin


def _urdf_path() -> pathlib.Path:
    share = pathlib.Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix/share/example-robot-data"
    return share / "robots/ur_description/urdf/ur5_robot.urdf"


def bench_ours(Q: np.ndarray, T: np.ndarray, rng: np.random.Generator) -> dict:
    n = len(Q)
    current = Q + rng.uniform(-0.05, 0.05, Q.shape)  # a servo step away
    m = min(n, 3000)
    for i in range(200):  # warm up
        kin.nearest(T[i], current[i])
    single_ns, inverse_ns = [], []
    for i in range(m):
        t0 = time.perf_counter_ns()
        kin.nearest(T[i], current[i])
        t1 = time.perf_counter_ns()
        kin.inverse(T[i])
        t2 = time.perf_counter_ns()
        single_ns.append(t1 - t0)
        inverse_ns.append(t2 - t1)
    batch_s, nbatch_s = [], []
    for _ in range(5):
        t0 = time.perf_counter()
        S, valid = kin.inverse_batch(T)
        t1 = time.perf_counter()
        qn, found = kin.nearest_batch(T, current)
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
        "single_nearest_median_us": statistics.median(single_ns) / 1e3,
        "single_nearest_p99_us": float(np.percentile(single_ns, 99)) / 1e3,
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


def bench_pybullet(Q: np.ndarray, T: np.ndarray, rng: np.random.Generator, **ik_kw) -> dict:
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
        times, pos_err, rot_err = [], [], []
        for q, Tg, quat in zip(Q, T_urdf, quats, strict=True):
            start = q + 0.5 * rng.choice([-1.0, 1.0], 6)
            for j, v in zip(movable, start, strict=True):
                pb.resetJointState(body, j, v, physicsClientId=cid)
            t0 = time.perf_counter_ns()
            sol = pb.calculateInverseKinematics(
                body, tool0, Tg[:3, 3].tolist(), quat.tolist(), physicsClientId=cid, **ik_kw
            )
            times.append(time.perf_counter_ns() - t0)
            for j, v in zip(movable, sol, strict=True):
                pb.resetJointState(body, j, v, physicsClientId=cid)
            st = pb.getLinkState(body, tool0, computeForwardKinematics=True, physicsClientId=cid)
            pos_err.append(float(np.linalg.norm(np.array(st[4]) - Tg[:3, 3])))
            R = np.reshape(pb.getMatrixFromQuaternion(st[5]), (3, 3))
            c = (np.trace(R.T @ Tg[:3, :3]) - 1.0) / 2.0
            rot_err.append(math.degrees(math.acos(min(1.0, max(-1.0, c)))))
    finally:
        pb.disconnect(cid)
    pos_err = np.array(pos_err)
    return {
        "settings": ik_kw or "defaults",
        "poses": len(Q),
        "median_us_per_solve": statistics.median(times) / 1e3,
        "fraction_within_0.1mm": float((pos_err < 1e-4).mean()),
        "fraction_within_0.1mm_and_0.1deg": float(
            ((pos_err < 1e-4) & (np.array(rot_err) < 0.1)).mean()
        ),
        "median_pos_err_mm": float(np.median(pos_err) * 1e3),
        "median_rot_err_deg": float(np.median(rot_err)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=10_000)
    ap.add_argument("--peer-poses", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    Q = rng.uniform(-math.pi, math.pi, (args.poses, 6))
    T = kin.forward_batch(Q)
    ours = bench_ours(Q, T, rng)
    k = min(args.peer_poses, args.poses)
    peer = bench_pybullet(Q[:k], T[:k], np.random.default_rng(args.seed + 1))
    peer_tuned = bench_pybullet(
        Q[:k], T[:k], np.random.default_rng(args.seed + 1),
        maxNumIterations=200, residualThreshold=1e-10,
    )  # fmt: skip
    out = {
        "bench": "ik",
        "model": "ur5",
        "ours": ours,
        "pybullet_calculateInverseKinematics": peer,
        "pybullet_calculateInverseKinematics_200_iterations": peer_tuned,
        "targets": {
            "single_nearest_median_us": 50.0,
            "batch_inverse_us_per_pose": 2.0,
            "fraction_solutions_exact_1e-9": 1.0,
        },
        "met": {
            "single": ours["single_nearest_median_us"] <= 50.0,
            "batch": ours["batch_inverse_us_per_pose"] <= 2.0,
            "exact": ours["fraction_solutions_exact_1e-9"] == 1.0,
        },
        "frames": {
            "T_urdfbase_dhbase": kin.T_urdfbase_dhbase.tolist(),
            "T_dhflange_tool0": kin.T_dhflange_tool0.tolist(),
        },
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
