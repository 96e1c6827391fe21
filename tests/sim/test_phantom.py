"""The phantom rig: a head on a second UR arm playing the motion profiles through servoJ."""

from __future__ import annotations

import time

import numpy as np
import pytest
from numpy.testing import assert_allclose

from tmsbot import robot as kin
from tmsbot.schemas.geometry import pose_error
from tmsbot.schemas.robot import JOINT_SPEED_LIMITS_RAD_S
from tmsbot.sim.kinect import KinectNoise
from tmsbot.sim.motion import make_profile
from tmsbot.sim.phantom import (
    PHANTOM_BASES,
    PHANTOM_MAX_ACC_RAD_S2,
    T_FLANGE_HEAD,
    PhantomRig,
    attach_phantom,
    flange_goal,
    serve_phantom,
)
from tmsbot.sim.world import Q_HOME, T_BASE_HEAD0, SimWorld

PROFILES = ("sudden_turns", "random_smooth", "breathing", "nod_8deg", "turn_12deg", "drift")


def _segment_distance(a0, a1, b0, b1, n: int = 25) -> float:
    s = np.linspace(0.0, 1.0, n)[:, None]
    P, Q = a0 + s * (a1 - a0), b0 + s * (b1 - b0)
    return float(np.min(np.linalg.norm(P[:, None] - Q[None], axis=2)))


@pytest.mark.parametrize("model", ["ur5", "ur3"])
@pytest.mark.parametrize("name", ["sudden_turns", "random_smooth", "nod_8deg"])
def test_the_rig_plays_a_profile_within_its_limits(model, name):
    rig = PhantomRig(model)
    try:
        profile = make_profile(name)
        rig.play(profile)
        speeds, accels, errors = [], [], []
        qd_prev = rig.robot.qd()
        for k in range(1, 1001):  # 8 s of 8 ms periods
            rig.advance(k * rig.dt)
            qd = rig.robot.qd()
            speeds.append(np.abs(qd))
            accels.append(np.abs(qd - qd_prev) / rig.dt)
            qd_prev = qd
            d_m, a_rad = pose_error(rig.T_base_head(), T_BASE_HEAD0 @ profile.pose(rig.t_s))
            errors.append((d_m * 1e3, np.degrees(a_rad)))
        errors = np.asarray(errors)
        # servoJ's lag is led by the player: the head follows the profile on its own time.
        assert errors[:, 0].max() < 0.1 and errors[:, 1].max() < 0.2, errors.max(axis=0)
        assert rig.unreachable == 0
        assert np.all(np.max(speeds, axis=0) <= np.asarray(JOINT_SPEED_LIMITS_RAD_S[model]))
        assert np.max(accels) <= PHANTOM_MAX_ACC_RAD_S2 * (1 + 1e-9)
    finally:
        rig.close()


@pytest.mark.parametrize("model", ["ur5", "ur3"])
def test_placement_keeps_the_wrist_clear_and_the_arms_apart(model):
    """Every pose of every profile (30 s each, every 50 ms) is reached with |sin q5| >= 0.9 and
    the phantom's links >= 0.25 m from the coil robot's at its home joints."""
    T_base_pb = PHANTOM_BASES[model]
    coil = kin.link_segments(Q_HOME, "ur5")
    q = None
    s5, gap = 1.0, np.inf
    for name in PROFILES:
        profile = make_profile(name)
        for t in np.arange(0.0, 30.0, 0.05):
            goal = flange_goal(T_BASE_HEAD0 @ profile.pose(t), T_base_pb, T_FLANGE_HEAD)
            q = kin.inverse(goal, model)[0] if q is None else kin.nearest(goal, q, model)
            assert q is not None, (name, t)
            s5 = min(s5, abs(np.sin(q[4])))
            if round(t / 0.05) % 10 == 0:
                links = kin.link_segments(q, model) @ T_base_pb[:3, :3].T + T_base_pb[:3, 3]
                for a in links:
                    for b in coil:
                        gap = min(gap, _segment_distance(a[0], a[1], b[0], b[1]))
    assert s5 >= 0.9
    assert gap >= 0.25


def test_a_bad_model_is_refused():
    with pytest.raises(ValueError, match="'ur3' or 'ur5'"):
        PhantomRig("ur10")


def test_the_world_head_is_the_phantoms_forward_kinematics():
    """In a world the head is where the arm put it: the URDF FK (PyBullet), which the product's
    DH model reproduces from the joints alone; the profile moves it."""
    world = SimWorld(render_robot=False, noise=KinectNoise.off())
    rig = attach_phantom(world, None, "ur5", render=True)
    try:
        rig.play(make_profile("sudden_turns"))
        for t in np.arange(0.1, 3.0, 0.1):
            world.step(float(t))
            T_dh = rig.T_base_phantombase @ kin.forward(rig.robot.q(), "ur5") @ rig.T_flange_head
            assert_allclose(world.T_base_head, T_dh, atol=1e-7)
        moved_deg = np.degrees(pose_error(world.T_base_head, T_BASE_HEAD0)[1])
        assert moved_deg > 10.0  # the first turn (18 deg) is under way
        frame = world.render(with_truth=True)
        assert (frame.depth_mm > 0).sum() > 1000
        # A rebuilt world (a tool swap) keeps the rig, its clock going on.
        t_rig = rig.t_s
        world2 = SimWorld(
            render_robot=False, noise=KinectNoise.off(), T_base_head0=world.T_base_head
        )
        assert attach_phantom(world2, rig, "ur5", render=False) is rig
        world2.step(0.5)
        assert rig.t_s == pytest.approx(t_rig + 0.5, abs=rig.dt)
        world2.close()
    finally:
        world.close()
        rig.close()


_CLIENT = """
import json, sys, time
import rtde_receive
r = rtde_receive.RTDEReceiveInterface(sys.argv[1], 125.0)
rows = []
for _ in range(40):
    rows.append([r.getTimestamp(), *r.getActualQ()])
    time.sleep(0.02)
r.disconnect()
print(json.dumps(rows))
"""


def test_the_served_controller_reports_the_rigs_joints_and_clock():
    """A ur_rtde receive interface (its own process: the library holds the GIL while it
    connects) reads the phantom's joints, stamped by the rig's own time."""
    pytest.importorskip("rtde_receive")
    import json
    import subprocess
    import sys
    import threading

    from tmsbot.services.ports import free_loopback_host

    rig = PhantomRig("ur5")
    host = free_loopback_host()
    servers = serve_phantom(rig, host)
    rig.play(make_profile("sudden_turns"))
    states: dict[float, np.ndarray] = {}
    stop = threading.Event()

    def step() -> None:
        t0 = time.monotonic()
        while not stop.is_set():
            rig.advance(time.monotonic() - t0)
            states[round(rig.t_s, 6)] = rig.robot.q()
            time.sleep(0.004)

    stepper = threading.Thread(target=step, daemon=True)
    stepper.start()
    try:
        out = subprocess.run(
            [sys.executable, "-c", _CLIENT, host], capture_output=True, text=True, timeout=60
        )
        assert out.returncode == 0, out.stderr
        rows = np.asarray(json.loads(out.stdout))
    finally:
        stop.set()
        stepper.join(timeout=2)
        servers.close()
        rig.close()
    assert np.all(np.diff(rows[:, 0]) >= 0) and rows[-1, 0] > rows[0, 0]
    matched = 0
    for ts, *q in rows:
        # The controller's timestamp is a rig time the arm stood at, with those joints.
        key = round(ts, 6)
        if key in states:
            assert_allclose(q, states[key], atol=1e-12)
            matched += 1
    assert matched >= len(rows) // 2
