"""Tests of services/robot_driver/interpolate.py: bounded speed and acceleration, no overshoot."""

import numpy as np
import pytest

from tmsbot.services.robot_driver.interpolate import (
    CommandSmoother,
    Follower,
    braking_distance,
    follow_step,
)

V = np.full(6, 1.5)
A = np.full(6, 8.0)
DT = 0.008


def run(follower, targets, qd_targets=None):
    qs, qds = [follower.q.copy()], [follower.qd.copy()]
    for k, target in enumerate(targets):
        q, qd = follower.step(target, None if qd_targets is None else qd_targets[k])
        qs.append(q.copy())
        qds.append(qd.copy())
    return np.array(qs), np.array(qds)


def test_static_target_reached_within_limits_without_overshoot():
    rng = np.random.default_rng(0)
    f = Follower(V, A, DT)
    f.reset(np.zeros(6))
    target = rng.uniform(-1.0, 1.0, 6)
    qs, qds = run(f, [target] * 400)
    assert np.abs(qds).max() <= 1.5 + 1e-12
    assert np.abs(np.diff(qds, axis=0)).max() / DT <= 8.0 + 1e-9
    np.testing.assert_allclose(qs[-1], target, atol=1e-12)
    overshoot = (qs - target) * np.sign(target)
    assert overshoot.max() <= 8.0 * DT**2  # discrete braking: at most a_max dt^2


def test_moving_target_is_followed_without_lag_once_caught_up():
    f = Follower(V, A, DT)
    f.reset(np.zeros(6))
    t = np.arange(300) * DT
    v = np.array([0.2, -0.1, 0.3, 0.0, 0.05, -0.25])
    targets = t[:, None] * v
    qs, _ = run(f, targets, [v] * len(t))
    np.testing.assert_allclose(qs[-1], targets[-1] + v * DT, atol=1e-9)


def test_hold_brakes_at_the_acceleration_limit():
    f = Follower(V, A, DT)
    f.reset(np.zeros(6))
    run(f, [np.full(6, 1.0)] * 30)  # moving fast now
    q0, qd0 = f.q.copy(), f.qd.copy()
    for _ in range(60):
        f.hold()
    np.testing.assert_allclose(f.qd, 0.0)
    travelled = np.abs(f.q - q0)
    assert np.all(travelled <= braking_distance(qd0, A) + np.abs(qd0) * DT + 1e-12)


def test_rejections():
    with pytest.raises(ValueError, match=r"q must be \(6,\), got \(5,\)"):
        follow_step(np.zeros(5), np.zeros(6), np.zeros(6), np.zeros(6), DT, V, A)
    with pytest.raises(ValueError, match="q_target must be finite"):
        follow_step(np.zeros(6), np.zeros(6), np.full(6, np.nan), np.zeros(6), DT, V, A)
    with pytest.raises(ValueError, match="dt_s must be > 0"):
        follow_step(np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6), 0.0, V, A)
    with pytest.raises(ValueError, match="reset"):
        Follower(V, A, DT).step(np.zeros(6))


def test_smoother_blends_commands_with_a_continuous_velocity():
    tau, dt = 0.05, 0.008
    sm = CommandSmoother(tau, dt)
    q0, q1 = np.zeros(6), np.array([0.01, -0.02, 0.005, 0.0, 0.03, -0.01])
    sm.reset(q0)
    steps = [sm.step(q1) for _ in range(int(round(tau / dt)) * 8)]
    out = np.array([q for q, _ in steps])
    # Every set-point lies on the segment q0 -> q1 (all joints in step: the coil stays between
    # the commands): the step response of two equal first-order stages, in closed form.
    s = out @ q1 / (q1 @ q1)
    np.testing.assert_allclose(out, s[:, None] * q1, atol=1e-15)
    assert np.all(np.diff(s) > 0) and s[-1] > 0.995
    a, n = sm.alpha, np.arange(1, len(s) + 1)
    np.testing.assert_allclose(s, 1 - (1 - a) ** n - n * a * (1 - a) ** n, atol=1e-12)
    # Its velocity is the set-points' own (what the follower feeds forward). It rises over
    # periods, not at once: per period it changes by at most about half of what one
    # first-order stage with the same lag would jump (alpha_1 / dt) on a command step.
    velocity = np.array([v for _, v in steps])
    np.testing.assert_allclose(velocity, np.diff(np.vstack([q0, out]), axis=0) / dt, atol=1e-12)
    speed = velocity @ q1 / (q1 @ q1)
    one_stage_jump = (1 - np.exp(-dt / tau)) / dt
    assert np.abs(np.diff(np.r_[0.0, speed])).max() < 0.55 * one_stage_jump
    # A ramp is followed at its own speed, tau behind (what the compensator predicts away).
    sm.reset(q0)
    v = q1 / 0.2
    for k in range(1, 200):
        q_s, qd_s = sm.step(v * k * dt)
    np.testing.assert_allclose(qd_s, v, rtol=1e-6)
    np.testing.assert_allclose(v * 199 * dt - q_s, v * tau, rtol=1e-6)
    # Noise averages out: white noise on a fixed command shrinks at least as much as through
    # one stage, by sqrt(alpha / (2 - alpha)).
    rng = np.random.default_rng(0)
    sm.reset(q0)
    noisy = np.array([sm.step(rng.normal(0, 1e-3, 6))[0] for _ in range(5000)])[100:]
    assert noisy.std() < 1e-3 * np.sqrt(sm.alpha / (2 - sm.alpha))


def test_smoother_off_and_from_first_command():
    sm = CommandSmoother(0.0, 0.008)
    q = np.arange(6) * 0.1
    np.testing.assert_array_equal(sm.step(q)[0], q)
    np.testing.assert_array_equal(sm.step(2 * q)[1], 0.0)  # off: no velocity
    sm = CommandSmoother(0.05, 0.008)
    np.testing.assert_array_equal(sm.step(q)[0], q)  # no reset: starts at the first command
    with pytest.raises(ValueError, match="tau_s must be >= 0"):
        CommandSmoother(-1.0, 0.008)


def test_step_together_lands_on_the_path_or_slows_every_joint_alike():
    dt, a = 0.008, np.full(6, 10.0)
    f = Follower(np.full(6, 1.5), a, dt)
    f.reset(np.zeros(6))
    # A reachable path point: landed on exactly, the velocity is the step's.
    near = np.array([1e-4, -2e-4, 0.0, 3e-4, 0.0, 1e-4])
    q, qd, limited = f.step_together(near)
    assert not limited
    np.testing.assert_array_equal(q, near)
    np.testing.assert_allclose(qd, near / dt)
    # A jump: every joint's velocity changes by the same fraction of what landing needs, the
    # largest within the acceleration limit, so the set-point moves along the jump's line.
    f.reset(np.zeros(6))
    jump = np.array([0.05, -0.10, 0.02, 0.0, 0.08, -0.01])
    q, qd, limited = f.step_together(jump)
    assert limited
    assert np.abs(qd).max() == pytest.approx(a[0] * dt)  # the joint with most to do is at a*dt
    np.testing.assert_allclose(np.cross(q[:3], jump[:3]), 0.0, atol=1e-15)
    np.testing.assert_allclose(q / np.linalg.norm(q), jump / np.linalg.norm(jump), atol=1e-12)
    with pytest.raises(ValueError, match="reset"):
        Follower(np.full(6, 1.5), a, dt).step_together(jump)


def test_shorter_steps_keep_the_limits_and_the_smoothers_lag():
    """The driver steps at once when a command arrives between periods: steps of any length
    up to the period keep the follower's speed and acceleration limits, and the smoother's
    lag on a ramp stays its time constant (a backward-Euler stage lags a ramp by exactly T)."""
    rng = np.random.default_rng(1)
    f = Follower(V, A, DT)
    f.reset(np.zeros(6))
    target = rng.uniform(-1.0, 1.0, 6)
    qd_before = np.zeros(6)
    for _ in range(1500):
        dt = rng.uniform(1e-4, DT)
        _, qd = f.step(target, None, dt)
        assert np.abs(qd).max() <= 1.5 + 1e-12
        assert np.abs(qd - qd_before).max() / dt <= 8.0 + 1e-9
        qd_before = qd.copy()
    np.testing.assert_allclose(f.q, target, atol=1e-12)

    tau = 0.05
    smoother = CommandSmoother(tau, DT)
    v = np.array([0.2, -0.1, 0.3, 0.0, 0.05, -0.25])
    t = 0.0
    smoother.reset(np.zeros(6))
    for _ in range(600):
        dt = rng.choice([DT, rng.uniform(1e-4, DT)])
        t += dt
        q, qd = smoother.step(v * t, dt)
    np.testing.assert_allclose(q, v * (t - tau), atol=1e-6)
    np.testing.assert_allclose(qd, v, atol=1e-4)
    with pytest.raises(ValueError, match="dt_s must be > 0"):
        smoother.step(v, 0.0)
    with pytest.raises(ValueError, match="dt_s must be > 0"):
        f.step(target, None, -1.0)
