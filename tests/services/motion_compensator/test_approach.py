"""Tests of services/motion_compensator/approach.py: clear of the inflated head, ends on target."""

import numpy as np
import pytest

from tmsbot.services.motion_compensator import approach
from tmsbot.services.motion_compensator.safety import HeadModel

HEAD = HeadModel(np.array([0.105, 0.092, 0.130]))
MARGIN = 0.02


def coil_facing_head(direction, radius_m, spin=0.0):
    """Coil at radius along direction, +z pointing into the head (toward the centre)."""
    u = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    z = -u
    x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    x = np.cos(spin) * x + np.sin(spin) * np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = radius_m * u
    return T


C3 = (0.0, np.cos(np.radians(50)), np.sin(np.radians(50)))
TARGET = coil_facing_head(C3, 0.100)  # on the scalp: inside the ellipsoid


def check_path(path, T_start, T_target):
    np.testing.assert_allclose(path.waypoints[0], T_start, atol=1e-12)
    np.testing.assert_allclose(path.pose_at(path.duration_s + 1.0), T_target, atol=1e-12)
    samples = path.sample(0.005)
    d_inflated = HEAD.inflated(MARGIN).distance_m(samples[:, :3, 3])
    d_head = HEAD.distance_m(samples[:, :3, 3])
    d_target = HEAD.distance_m(T_target[:3, 3])
    d_start = HEAD.distance_m(T_start[:3, 3])
    inside = d_inflated <= 0
    # Inside the inflated model only on the axis legs, and never deeper than their inner ends.
    assert np.all(d_head[inside] >= min(d_target, d_start) - 1e-9)
    # Speeds within the limits (finite differences of the samples, 1 % slack).
    v = np.linalg.norm(np.diff(samples[:, :3, 3], axis=0), axis=1) / 0.005
    assert v.max() <= approach.Limits.from_settings().speed_m_s * 1.01
    return d_inflated


def test_approach_from_above_the_target():
    start = coil_facing_head(C3, 0.15)
    path = approach.plan_approach(start, TARGET, HEAD, MARGIN, 0.09)
    check_path(path, start, TARGET)


def test_approach_from_the_other_side_goes_round_the_head():
    start = coil_facing_head((0.0, -1.0, 0.2), 0.25, spin=1.0)
    path = approach.plan_approach(start, TARGET, HEAD, MARGIN, 0.09)
    d = check_path(path, start, TARGET)
    assert len(path.waypoints) > 3  # at least one via point
    # Between leaving the start and the last leg, the path stays outside the inflated model.
    last_leg_start = path.duration_s - path.profiles[-1, 1]
    n = int(last_leg_start / 0.005)
    assert d[:n].min() > 0


def test_approach_from_inside_the_margin_first_backs_out_along_the_axis():
    start = coil_facing_head((0.3, 1.0, 0.5), 0.11)
    path = approach.plan_approach(start, TARGET, HEAD, MARGIN, 0.09)
    check_path(path, start, TARGET)
    out = path.waypoints[1][:3, 3] - start[:3, 3]
    np.testing.assert_allclose(out / np.linalg.norm(out), -start[:3, 2], atol=1e-9)


def test_retreat_goes_out_along_the_axis():
    path = approach.plan_retreat(TARGET, HEAD, MARGIN, 0.05)
    end = path.waypoints[-1]
    assert HEAD.inflated(MARGIN).distance_m(end[:3, 3]) > 0.04
    np.testing.assert_allclose(end[:3, :3], TARGET[:3, :3], atol=1e-12)


def test_lspb_profile():
    t_acc, duration, peak = approach.lspb(1.0, 0.5, 1.0)
    assert (t_acc, duration, peak) == (0.5, 2.5, 0.5)
    t_acc, duration, peak = approach.lspb(0.01, 0.5, 1.0)  # triangular
    np.testing.assert_allclose((t_acc, duration, peak), (0.1, 0.2, 0.1))


def test_rejections():
    outward = TARGET.copy()
    outward[:3, :3] = outward[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # coil axis points out
    with pytest.raises(ValueError, match="deeper into the head model"):
        approach.plan_approach(coil_facing_head(C3, 0.2), outward, HEAD)
    with pytest.raises(ValueError, match=r"T_head_start must be \(4, 4\)"):
        approach.plan_approach(np.eye(3), TARGET, HEAD)
    with pytest.raises(ValueError, match="speed_m_s must be finite and > 0"):
        approach.Limits(0.0, 1.0, 1.0, 1.0)


def test_rejoin_goes_straight_when_the_chord_keeps_clear():
    """A held coil 8 mm beside the target, as far out: one paced chord to the target."""
    start = coil_facing_head(C3, 0.100)
    start[:3, 3] += 0.008 * start[:3, 0]  # along the coil's x: tangent to the scalp
    path, direct = approach.plan_rejoin(start, TARGET, HEAD, MARGIN)
    assert direct and len(path.waypoints) == 2
    np.testing.assert_allclose(path.pose_at(path.duration_s), TARGET, atol=1e-12)
    d = approach.path_clearance_m(path, HEAD, 0.005)
    ends = HEAD.distance_m(np.stack([start[:3, 3], TARGET[:3, 3]]))
    assert d.min() >= ends.min() - 0.001
    speeds = np.linalg.norm(np.diff(path.sample(0.005)[:, :3, 3], axis=0), axis=1) / 0.005
    assert speeds.max() <= approach.Limits.from_settings().speed_m_s * 1.001


def test_rejoin_goes_round_when_the_chord_would_dip_into_the_head():
    """Held 90 deg round the head from the target: the chord cuts 50 mm into the model, so
    the route is the first approach's (out, round, in)."""
    start = coil_facing_head((0.0, np.cos(np.radians(140)), np.sin(np.radians(140))), 0.100)
    path, direct = approach.plan_rejoin(start, TARGET, HEAD, MARGIN)
    assert not direct and len(path.waypoints) > 2
    check_path(path, start, TARGET)


def test_rejoin_refuses_a_negative_allowance():
    with pytest.raises(ValueError, match="max_dip_m must be >= 0"):
        approach.plan_rejoin(TARGET, TARGET, HEAD, MARGIN, max_dip_m=-1.0)


def test_limits_come_from_the_settings_the_compensator_runs_with():
    from tmsbot.services.motion_compensator.compensator import Compensator
    from tmsbot.services.motion_compensator.config import MotionCompensatorSettings

    s = MotionCompensatorSettings(approach_speed_m_s=0.02, approach_acc_deg_s2=30.0)
    limits = approach.Limits.from_settings(s)
    assert limits.speed_m_s == 0.02 and limits.acc_rad_s2 == pytest.approx(np.radians(30.0))
    assert Compensator(s, 0).limits == limits
    with pytest.raises(TypeError):
        approach.Limits()  # no defaults of its own
