"""Tests of services/motion_compensator/safety.py: one test per gate, the head model, the latch."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.services.motion_compensator import safety

HEAD = safety.HeadModel(np.array([0.105, 0.092, 0.130]))


def translated(x, y, z, T=None):
    T = np.eye(4) if T is None else T.copy()
    T[:3, 3] = (x, y, z)
    return T


def test_age_gate():
    assert safety.gate_age(1_000, 1_000 + 99_000_000, 100_000_000) is None
    v = safety.gate_age(0, 150_000_000, 100_000_000)
    assert v.kind == "stale" and "150 ms" in v.detail


def test_lost_gate():
    assert safety.gate_lost("TRACKING") is None
    assert safety.gate_lost("LOST").kind == "lost"
    assert safety.gate_lost("INITIALISING").kind == "lost"


def test_speed_gate_linear_and_angular():
    T0 = np.eye(4)
    dt = 33_000_000
    assert safety.gate_speed(T0, 0, translated(0.001, 0, 0), dt, 0.1, 1.5) is None  # 30 mm/s
    v = safety.gate_speed(T0, 0, translated(0.005, 0, 0), dt, 0.1, 1.5)  # 150 mm/s
    assert v.kind == "speed" and "mm/s" in v.detail
    R = np.eye(4)
    R[:3, :3] = Rotation.from_rotvec([0, 0, np.radians(5)]).as_matrix()  # 150 deg/s
    assert safety.gate_speed(T0, 0, R, dt, 0.1, np.radians(90)).detail.endswith("deg/s")
    with pytest.raises(ValueError, match="must be after"):
        safety.gate_speed(T0, dt, T0, dt, 0.1, 1.5)


def test_workspace_gate():
    lo, hi = np.array([0.0, -0.5, 0.0]), np.array([1.0, 0.5, 1.0])
    assert safety.gate_workspace(translated(0.5, 0, 0.5), lo, hi) is None
    v = safety.gate_workspace(translated(0.5, 0.6, 0.5), lo, hi)
    assert v.kind == "workspace" and "coil y" in v.detail


def test_head_model_distances():
    np.testing.assert_allclose(HEAD.distance_m([0.105, 0, 0]), 0.0, atol=1e-12)
    np.testing.assert_allclose(HEAD.distance_m([0, 0, 0.2]), 0.07, atol=1e-12)
    np.testing.assert_allclose(HEAD.distance_m([0, -0.08, 0]), -0.012, atol=1e-12)
    assert HEAD.distance_m([0, 0, 0]) < 0
    np.testing.assert_allclose(HEAD.inflated(0.02).distance_m([0, 0, 0.2]), 0.05, atol=1e-12)
    with pytest.raises(ValueError, match="semi_axes_m must be > 0"):
        safety.HeadModel(np.array([0.1, 0.0, 0.1]))


def test_proximity_gate_allows_the_target_and_refuses_deeper():
    # A target taught on the scalp, 9 mm inside the (generous) ellipsoid along +z.
    T_target = translated(0, 0, 0.121)
    ref = safety.proximity_reference_m(HEAD, T_target, min_clearance_m=0.0)
    np.testing.assert_allclose(ref, -0.009, atol=1e-12)
    assert safety.gate_proximity(T_target, HEAD, ref, 0.002) is None
    assert safety.gate_proximity(translated(0, 0, 0.150), HEAD, ref, 0.002) is None  # further out
    assert safety.gate_proximity(translated(0, 0, 0.120), HEAD, ref, 0.002) is None  # within tol
    v = safety.gate_proximity(translated(0, 0, 0.115), HEAD, ref, 0.002)  # 6 mm deeper
    assert v.kind == "proximity"
    # A target taught far out: the clearance setting becomes the reference.
    ref_far = safety.proximity_reference_m(HEAD, translated(0, 0, 0.2), min_clearance_m=0.01)
    assert ref_far == 0.01
    assert safety.gate_proximity(translated(0, 0, 0.135), HEAD, ref_far, 0.002).kind == "proximity"


def test_proximity_gate_lets_a_coil_the_head_came_into_back_out():
    T_target = translated(0, 0, 0.121)
    ref = safety.proximity_reference_m(HEAD, T_target, min_clearance_m=0.0)
    deep, less_deep = translated(0, 0, 0.105), translated(0, 0, 0.110)
    d_now = float(HEAD.distance_m([0, 0, 0.105]))
    # The coil is already 16 mm deeper than the target (the head moved into it): a goal 5 mm
    # further out is allowed, standing still is allowed, going deeper still is refused.
    assert safety.gate_proximity(less_deep, HEAD, ref, 0.002, from_m=d_now) is None
    assert safety.gate_proximity(deep, HEAD, ref, 0.002, from_m=d_now) is None
    deeper = safety.gate_proximity(translated(0, 0, 0.100), HEAD, ref, 0.002, from_m=d_now)
    assert deeper.kind == "proximity"
    # Without the present distance the same outward goal is refused, as before.
    assert safety.gate_proximity(less_deep, HEAD, ref, 0.002).kind == "proximity"


def test_step_gate():
    T = translated(0.5, 0, 0.3)
    assert safety.gate_step(T, translated(0.504, 0, 0.3), 0.005, np.radians(3)) is None
    assert safety.gate_step(T, translated(0.51, 0, 0.3), 0.005, np.radians(3)).kind == "step"
    turned = T.copy()
    turned[:3, :3] = Rotation.from_rotvec([np.radians(5), 0, 0]).as_matrix()
    assert "deg" in safety.gate_step(T, turned, 0.005, np.radians(3)).detail


def test_latch_announces_transitions_once_and_counts():
    latch = safety.SafetyLatch()
    assert latch.update(None) is None
    first = latch.update(safety.Verdict("lost", "a"))
    assert (first.kind, first.action) == ("lost", "hold")
    assert all(latch.update(safety.Verdict("lost", "a")) is None for _ in range(29))
    assert latch.update(safety.Verdict("stale", "b")).kind == "stale"
    assert latch.update(None).kind == "resume"
    assert latch.update(None) is None
    assert latch.counts == {"lost": 30, "stale": 1} and latch.events == 3


def test_point_distance_is_the_array_distance():
    head = safety.HeadModel(np.array([0.09, 0.11, 0.13]), np.array([0.01, -0.02, 0.03]))
    rng = np.random.default_rng(5)
    points = np.vstack([rng.normal(0.0, 0.15, (500, 3)), head.centre_m, head.centre_m + 1e-13])
    expected = head.distance_m(points)
    got = [head.point_distance_m(p) for p in points]
    assert all(isinstance(d, float) for d in got)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)
    assert head.point_distance_m([0.01, -0.02, 0.03]) == -0.09  # the centre: the shortest axis


def test_limit_step_equals_the_scipy_formula():
    rng = np.random.default_rng(6)
    for _ in range(200):
        T_ref = np.eye(4)
        T_ref[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        T_ref[:3, 3] = rng.normal(0.0, 0.3, 3)
        delta = np.eye(4)
        delta[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, 0.2, 3)).as_matrix()
        delta[:3, 3] = rng.normal(0.0, 0.01, 3)
        T_goal = T_ref @ delta
        max_m, max_rad = rng.uniform(0.001, 0.02), rng.uniform(0.01, 0.3)
        d, a = (
            np.linalg.norm(delta[:3, 3]),
            np.linalg.norm(Rotation.from_matrix(delta[:3, :3]).as_rotvec()),
        )
        fraction = min(1.0, max_m / d, max_rad / a)
        expected = T_goal
        if fraction < 1.0:
            step = np.eye(4)
            step[:3, :3] = Rotation.from_rotvec(
                fraction * Rotation.from_matrix(delta[:3, :3]).as_rotvec()
            ).as_matrix()
            step[:3, 3] = fraction * delta[:3, 3]
            expected = T_ref @ step
        np.testing.assert_allclose(
            safety.limit_step(T_ref, T_goal, max_m, max_rad), expected, atol=1e-12
        )
