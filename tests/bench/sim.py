"""Benchmark: sustained simulator frame rate (robot step + depth render at 30 Hz) with the full
scene, render time and CPU share; PyBullet's TinyRenderer at 512x424 as the peer."""

import json
import os
import time

import numpy as np
import psutil


def main(duration_s: float = 10.0, rate_hz: float = 30.0) -> dict:
    from tmsbot.sim.motion import make_profile
    from tmsbot.sim.world import Q_HOME, SimWorld

    proc = psutil.Process()
    world = SimWorld(profile=make_profile("random_smooth", seed=0))
    world.render()  # warm-up
    period = 1.0 / rate_hz
    render_ms, step_ms = [], []
    frames, late = 0, 0
    cpu0 = proc.cpu_times()
    wall0 = time.perf_counter()
    next_t = wall0
    q_amp = np.array([0.05, 0.05, 0.05, 0.1, 0.1, 0.1])
    while True:
        now = time.perf_counter()
        if now - wall0 >= duration_s:
            break
        if now < next_t:
            time.sleep(next_t - now)
        t_sim = time.perf_counter() - wall0
        # keep the arm moving (small sinusoidal targets, within the jump limit)
        world.robot.command(Q_HOME + q_amp * np.sin(2.0 * np.pi * 0.2 * t_sim), stamp_ns=frames)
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
    cpu_s = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    world.close()

    # Peer: PyBullet's own TinyRenderer, same robot, 512x424 depth, in DIRECT mode.
    import pybullet as pb

    from tmsbot.sim.robot import SimRobot

    with SimRobot(q0=Q_HOME) as robot:
        view = pb.computeViewMatrix([0.3, 1.1, 0.8], [0.5, 0.0, 0.25], [0, 0, 1])
        proj = pb.computeProjectionMatrixFOV(60.0, 512 / 424, 0.5, 4.5)
        pb.getCameraImage(512, 424, view, proj, physicsClientId=robot.client_id)
        tiny = []
        for _ in range(5):
            t0 = time.perf_counter()
            pb.getCameraImage(
                512, 424, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=robot.client_id
            )
            tiny.append((time.perf_counter() - t0) * 1e3)

    return {
        "bench": "sim",
        "scene": "head (20k tris) + coil + 7 UR5 collision links, 512x424, random_smooth head, "
        "arm moving",
        "duration_s": round(wall, 2),
        "target_hz": rate_hz,
        "achieved_hz": round(frames / wall, 2),
        "late_frames": late,
        "render_ms_mean": round(float(np.mean(render_ms)), 2),
        "render_ms_p50": round(float(np.percentile(render_ms, 50)), 2),
        "render_ms_p99": round(float(np.percentile(render_ms, 99)), 2),
        "step_ms_mean": round(float(np.mean(step_ms)), 3),
        "cpu_percent_of_one_core": round(100.0 * cpu_s / wall, 1),
        "cores": os.cpu_count(),
        "open3d_nthreads": 1,
        "peer_pybullet_tinyrenderer_ms_mean": round(float(np.mean(tiny)), 2),
        "peer_pybullet_tinyrenderer_ms_min": round(float(np.min(tiny)), 2),
    }


if __name__ == "__main__":
    print(json.dumps(main()))
