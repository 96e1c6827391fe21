"""Tests for sim/motion.py: every profile is smooth, starts at identity and obeys its limits."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.sim.motion import make_profile, peak_speeds

MAX_V = 0.030
MAX_W = np.radians(30.0)


@pytest.mark.parametrize(
    "name,kw",
    [
        ("still", {}),
        ("drift", {}),
        ("breathing", {}),
        ("sudden_turns", {}),
        ("random_smooth", {"seed": 1}),
        ("random_smooth", {"seed": 2, "translation_m": 0.2, "rotation_rad": 1.5}),
        ("drift", {"velocity_m_s": (0.1, 0.0, 0.0), "omega_rad_s": (1.0, 0.0, 0.0)}),
        ("breathing", {"amplitude_m": (0.0, 0.0, 0.05), "pitch_amplitude_rad": 0.5}),
    ],
)
def test_profiles_start_at_identity_and_respect_default_speed_limits(name, kw):
    p = make_profile(name, **kw)
    np.testing.assert_allclose(p.pose(0.0), np.eye(4), atol=1e-12)
    v, w = peak_speeds(p, t_end_s=25.0, dt_s=2e-3)
    assert v <= MAX_V * 1.001
    assert w <= MAX_W * 1.001
    T = p.pose(3.3)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)


def test_custom_limits_are_honoured():
    p = make_profile("random_smooth", seed=5, max_speed_m_s=0.005, max_angular_speed_rad_s=0.05)
    v, w = peak_speeds(p, 30.0, 2e-3)
    assert v <= 0.005 * 1.001 and w <= 0.05 * 1.001


def test_breathing_is_periodic_at_quarter_hertz():
    p = make_profile("breathing")
    np.testing.assert_allclose(p.pose(1.0), p.pose(5.0), atol=1e-12)
    assert 0.001 < p.pose(1.0)[2, 3] < 0.005  # a few mm at the peak


def test_sudden_turns_reach_and_hold_18_degrees_yaw():
    p = make_profile("sudden_turns")
    hold = 1.5
    # after the first hold and the first (possibly stretched) turn, the yaw is 18 deg
    T = p.pose(hold + 1.3)
    yaw = Rotation.from_matrix(T[:3, :3]).as_euler("zyx", degrees=True)[0]
    np.testing.assert_allclose(yaw, 18.0, atol=1e-6)
    v, w = peak_speeds(p, 15.0, 1e-3)
    assert np.degrees(w) > 25.0  # it is a sudden turn, near the limit


def test_sudden_turns_run_at_requested_time_when_limits_allow():
    p = make_profile("sudden_turns", max_angular_speed_rad_s=np.radians(60.0))
    T = p.pose(1.5 + 0.7)
    yaw = Rotation.from_matrix(T[:3, :3]).as_euler("zyx", degrees=True)[0]
    np.testing.assert_allclose(yaw, 18.0, atol=1e-9)


def test_random_smooth_is_seeded_and_bounded():
    a, b, c = (make_profile("random_smooth", seed=s) for s in (7, 7, 8))
    np.testing.assert_array_equal(a.pose(4.2), b.pose(4.2))
    assert np.abs(a.pose(4.2) - c.pose(4.2)).max() > 1e-6
    ts = np.linspace(0, 120, 2001)
    xyz = np.array([a.pose(t)[:3, 3] for t in ts])
    assert np.abs(xyz).max() <= 0.010 + 1e-12


def _write_poses(tmp_path, kind):
    rng = np.random.default_rng(0)
    ts = np.arange(0.0, 2.01, 0.5)
    rots = Rotation.from_rotvec(rng.normal(scale=0.1, size=(len(ts), 3)))
    xyz = rng.normal(scale=0.005, size=(len(ts), 3)) + [0.5, 0.0, 0.3]
    if kind == "csv":
        path = tmp_path / "poses.csv"
        rows = ["t_s,x,y,z,qx,qy,qz,qw"]
        for t, p, q in zip(ts, xyz, rots.as_quat(), strict=True):
            rows.append(",".join(f"{x:.17g}" for x in [t, *p, *q]))
        path.write_text("\n".join(rows) + "\n")
    else:
        path = tmp_path / "poses.json"
        recs = []
        for t, p, R in zip(ts, xyz, rots.as_matrix(), strict=True):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, p
            recs.append({"t_s": t, "T": T.tolist()})
        path.write_text(json.dumps(recs))
    return path, ts, xyz, rots


@pytest.mark.parametrize("kind", ["csv", "json"])
def test_from_file_interpolates_and_is_relative_to_first(tmp_path, kind):
    path, ts, xyz, rots = _write_poses(tmp_path, kind)
    p = make_profile(
        "from_file",
        path=str(path),
        relative=False,
        max_speed_m_s=10.0,
        max_angular_speed_rad_s=10.0,
    )
    assert p.time_scale == 1.0
    T = p.pose(0.5)
    np.testing.assert_allclose(T[:3, 3], xyz[1], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], rots[1].as_matrix(), atol=1e-12)
    mid = p.pose(0.75)[:3, 3]
    np.testing.assert_allclose(mid, 0.5 * (xyz[1] + xyz[2]), atol=1e-12)
    rel = make_profile(
        "from_file", path=str(path), max_speed_m_s=10.0, max_angular_speed_rad_s=10.0
    )
    np.testing.assert_allclose(rel.pose(0.0), np.eye(4), atol=1e-12)
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = rots[0].as_matrix(), xyz[0]
    np.testing.assert_allclose(T0 @ rel.pose(1.3), p.pose(1.3), atol=1e-12)


def test_from_file_slows_down_fast_recordings(tmp_path):
    path, *_ = _write_poses(tmp_path, "csv")
    p = make_profile("from_file", path=str(path), max_speed_m_s=0.002, max_angular_speed_rad_s=0.05)
    assert p.time_scale > 1.0
    v, w = peak_speeds(p, p.duration_s, 1e-3)
    assert v <= 0.002 * 1.01 and w <= 0.05 * 1.01


def test_from_file_rejects_bad_files(tmp_path):
    bad = tmp_path / "p.csv"
    bad.write_text("t,a\n0,1\n")
    with pytest.raises(ValueError, match="header"):
        make_profile("from_file", path=str(bad))
    with pytest.raises(ValueError, match="does not exist"):
        make_profile("from_file", path=str(tmp_path / "missing.json"))
    txt = tmp_path / "p.txt"
    txt.write_text("")
    with pytest.raises(ValueError, match="csv or .json"):
        make_profile("from_file", path=str(txt))


def test_make_profile_rejects_unknown_names_and_arguments():
    with pytest.raises(ValueError, match="unknown motion profile 'wobble'"):
        make_profile("wobble")
    with pytest.raises(ValueError, match="bad arguments"):
        make_profile("still", speed=3)
    with pytest.raises(ValueError, match="max_speed_m_s"):
        make_profile("drift", max_speed_m_s=-1.0)


@pytest.mark.parametrize("name,axis,angle_deg", [("turn_12deg", 2, 12.0), ("nod_8deg", 1, 8.0)])
def test_turn_and_nod_reach_their_angle_within_a_second(name, axis, angle_deg):
    p = make_profile(name)
    np.testing.assert_allclose(p.pose(0.0), np.eye(4), atol=1e-12)
    ts = np.arange(0.0, 6.0, 0.01)
    rv = np.array([Rotation.from_matrix(p.pose(t)[:3, :3]).as_rotvec() for t in ts])
    angle = np.degrees(rv[:, axis])
    assert np.abs(np.delete(rv, axis, axis=1)).max() < 1e-12  # about that axis only
    start = ts[np.argmax(np.abs(angle) > 0.01)]
    done = ts[np.argmax(np.abs(angle) > angle_deg - 0.01)]
    assert 0.0 < done - start <= 1.0
    assert angle.max() == pytest.approx(angle_deg, abs=1e-9)
    _, w = peak_speeds(p, t_end_s=6.0, dt_s=2e-3)
    assert w <= MAX_W * 1.001


def test_shift_moves_the_head_by_its_displacement_then_stays():
    profile = make_profile("shift", dx_m=0.04, dy_m=-0.01, duration_s=4.0)
    np.testing.assert_allclose(profile.pose(0.0), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(profile.pose(4.0)[:3, 3], [0.04, -0.01, 0.0], atol=1e-12)
    np.testing.assert_allclose(profile.pose(30.0), profile.pose(4.0), atol=1e-12)
    v, w = peak_speeds(profile, 5.0)
    assert v <= 0.030 + 1e-6 and w == pytest.approx(0.0, abs=1e-9)
    slow = make_profile("shift", dx_m=0.04, duration_s=0.1, max_speed_m_s=0.01)
    assert peak_speeds(slow, 10.0)[0] <= 0.01 + 1e-6  # stretched to the limit
    with pytest.raises(ValueError, match="duration_s"):
        make_profile("shift", duration_s=0.0)
