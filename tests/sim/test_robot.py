"""Tests for sim/robot.py: motion limits, delay, protective stops, URDF vs DH kinematics."""

import numpy as np
import pytest

from tmsbot.sim.robot import SimRobot

Q0 = np.array([2.685, -1.889, 1.887, 0.443, 1.160, -0.189])


@pytest.fixture(scope="module")
def robot():
    r = SimRobot(q0=Q0)
    yield r
    r.close()


def test_joint_command_reaches_target_within_limit_time(robot):
    robot.reset(Q0)
    target = Q0 + np.array([0.2, -0.1, 0.15, 0.0, -0.2, 0.1])
    assert robot.command(target, stamp_ns=1) is None
    peak_v, peak_a, prev_qd = 0.0, 0.0, np.zeros(6)
    for _ in range(200):  # 1.6 s; 0.2 rad at <= 3.14 rad/s, 20 rad/s^2 needs ~0.2 s
        robot.step()
        peak_v = max(peak_v, np.abs(robot.qd()).max())
        peak_a = max(peak_a, (np.abs(robot.qd() - prev_qd) / robot.dt).max())
        prev_qd = robot.qd()
    np.testing.assert_allclose(robot.q(), target, atol=1e-12)
    np.testing.assert_allclose(robot.qd(), 0.0, atol=1e-12)
    assert peak_v <= 3.14 + 1e-9
    assert peak_a <= 20.0 * (1.0 + 1e-9)


def test_delay_cycles_hold_the_command_back():
    with SimRobot(q0=Q0, delay_cycles=3) as r:
        r.command(Q0 + 0.05, stamp_ns=5)
        for _ in range(3):
            r.step()
            np.testing.assert_array_equal(r.q(), Q0)
        r.step()
        assert np.all(r.q() > Q0)
        assert r.last_applied_stamp_ns == 5


def test_speed_limit_bounds_progress():
    with SimRobot(q0=Q0, max_joint_speed_rad_s=0.5, jump_horizon_s=1.0, delay_cycles=0) as r:
        r.command(Q0 + np.array([0.4, 0, 0, 0, 0, 0]), stamp_ns=0)
        for _ in range(50):  # 0.4 s
            r.step()
        assert r.q()[0] - Q0[0] <= 0.5 * 0.4 + 1e-9
        assert r.q()[0] - Q0[0] > 0.1


def test_moving_set_points_with_their_velocity_are_followed_without_lag(robot):
    """A servoJ-like stream: a set-point every period moving at 0.5 rad/s on every joint."""
    lag = {}
    for feed_forward in (False, True):
        robot.reset(Q0)
        v = np.full(6, 0.5) * np.array([1, -1, 1, -1, 1, -1])
        for k in range(1, 100):
            q_set = Q0 + v * k * robot.dt
            robot.command(q_set, stamp_ns=k, qd_target=v if feed_forward else None)
            robot.step()
        lag[feed_forward] = np.abs(q_set - robot.q()).max()
    # Braking toward every set-point lags about v^2 / (2 a) + a period (~0.008 rad); with the
    # set-points' velocity only the controller's one-period delay is left.
    assert lag[False] > 0.006
    assert lag[True] <= 0.5 * robot.dt * (robot.delay_cycles + 1) + 1e-9


def test_out_of_limit_command_is_a_protective_stop_with_no_motion(robot):
    robot.reset(Q0)
    bad = Q0.copy()
    bad[2] = 3.5  # elbow limit is +-pi
    stop = robot.command(bad, stamp_ns=7)
    assert stop is not None and "joint 2" in stop.reason and "outside" in stop.reason
    assert stop.stamp_ns == 7
    for _ in range(20):
        robot.step()
    np.testing.assert_array_equal(robot.q(), Q0)
    # later, valid commands are refused until the stop is cleared
    assert robot.command(Q0 + 0.01, stamp_ns=8) is stop
    robot.reset_protective_stop()
    assert robot.protective_stop is None
    assert robot.command(Q0 + 0.01, stamp_ns=9) is None


def test_jump_and_non_finite_commands_are_protective_stops(robot):
    robot.reset(Q0)
    stop = robot.command(Q0 + np.array([0, 0, 0, 1.0, 0, 0]), stamp_ns=1)
    assert stop is not None and "jump" in stop.reason
    robot.reset(Q0)
    assert "finite" in robot.command(np.full(6, np.nan), stamp_ns=2).reason
    robot.reset(Q0)
    assert "(6,)" in robot.command(np.zeros(5), stamp_ns=3).reason


def test_stop_during_motion_holds_position(robot):
    robot.reset(Q0)
    robot.command(Q0 + 0.2, stamp_ns=0)
    for _ in range(10):
        robot.step()
    q_mid = robot.q()
    robot.command(np.full(6, 10.0), stamp_ns=1)
    for _ in range(10):
        robot.step()
    np.testing.assert_array_equal(robot.q(), q_mid)
    np.testing.assert_array_equal(robot.qd(), np.zeros(6))


def test_link_poses_contain_tool0_and_base_is_world(robot):
    robot.reset(Q0)
    poses = robot.link_poses()
    assert {"base_link", "tool0", "wrist_3_link"} <= set(poses)
    np.testing.assert_allclose(poses["base"], np.eye(4), atol=1e-9)
    np.testing.assert_allclose(poses["tool0"], robot.T_base_tool0(), atol=0)
    # the URDF base_link is rotated by pi about z from the DH base
    np.testing.assert_allclose(robot.T_base_urdfbase[:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-9)


@pytest.mark.parametrize("model", ["ur3", "ur5", "ur10"])
def test_urdf_tool0_matches_dh_forward_kinematics(model):
    from tmsbot import robot as kin

    rng = np.random.default_rng(42)
    # World = DH base, so T_base_tool0 = inv(T_urdfbase_dhbase) @ T_urdfbase_tool0 = forward(q)
    # @ T_dhflange_tool0; the kinematics module documents both fixed transforms.
    T_dh_urdf = np.linalg.inv(kin.T_urdfbase_dhbase)
    with SimRobot(model) as r:
        np.testing.assert_allclose(r.T_base_urdfbase, np.linalg.inv(T_dh_urdf), atol=1e-9)
        pos_err, rot_err = 0.0, 0.0
        for q in rng.uniform(r.joint_limits[:, 0], r.joint_limits[:, 1], size=(1000, 6)):
            r.reset(q)
            T = r.T_base_tool0()
            F = kin.forward(q, model) @ kin.T_dhflange_tool0
            pos_err = max(pos_err, np.abs(T[:3, 3] - F[:3, 3]).max())
            rot_err = max(rot_err, np.abs(T[:3, :3] - F[:3, :3]).max())
    assert pos_err < 1e-6  # metres
    # PyBullet returns link orientations as quaternions good to ~1e-6 only
    assert rot_err < 3e-6


@pytest.mark.parametrize("model", ["ur3", "ur5", "ur10"])
def test_link_segments_run_through_every_urdf_link(model):
    """tmsbot.robot.link_segments (the head tracker's self-filter) against the URDF's links."""
    from tmsbot import robot as kin

    rng = np.random.default_rng(5)
    names = ("upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
    with SimRobot(model) as r:
        worst = 0.0
        for q in rng.uniform(r.joint_limits[:, 0], r.joint_limits[:, 1], size=(100, 6)):
            r.reset(q)
            links = r.link_poses()
            seg = kin.link_segments(q, model)
            a, ab = seg[:, 0], seg[:, 1] - seg[:, 0]
            for name in names:
                p = links[name][:3, 3]
                t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
                d = np.linalg.norm(p - a - t[:, None] * ab, axis=1).min()
                worst = max(worst, d)
    assert worst < 1e-6


def test_constructor_validation():
    with pytest.raises(ValueError, match="model must be one of"):
        SimRobot("ur7")
    with pytest.raises(ValueError, match="control_period_s"):
        SimRobot(control_period_s=0.0)
    with pytest.raises(ValueError, match=r"max_joint_speed_rad_s must be a finite \(6,\)"):
        SimRobot(max_joint_speed_rad_s=(1.0, 2.0))
    with pytest.raises(ValueError, match=r"q0 must be \(6,\)"):
        SimRobot(q0=np.zeros(3))


@pytest.mark.parametrize("servoj", [False, True])
def test_a_joint_driven_at_its_limit_stops_there(robot, servoj):
    """A set-point stream ending at wrist 3's -2 pi with its velocity fed forward (or servoj's
    lag) carried the joint past the limit: the joint state then failed its own schema."""
    lo = robot.joint_limits[5, 0]
    start = Q0.copy()
    start[5] = lo + 0.05
    robot.reset(start)
    robot.reset_protective_stop()
    v = np.zeros(6)
    v[5] = -2.0
    lowest = np.inf
    for k in range(1, 80):
        q_set = start + v * k * robot.dt
        q_set[5] = max(q_set[5], lo)  # the stream stops at the limit, its velocity does not
        if servoj:
            assert robot.servoj(q_set, stamp_ns=k, lookahead_time_s=0.03, gain=300.0) is None
        else:
            assert robot.command(q_set, stamp_ns=k, qd_target=v) is None
        robot.step()
        lowest = min(lowest, robot.q()[5])
    assert lowest >= lo
    assert robot.q()[5] == pytest.approx(lo, abs=1e-3)
