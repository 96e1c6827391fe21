"""Tests for tmsbot.services.ik_solver.cli: the `kin fk` and `kin ik` commands."""

import json

import numpy as np
from typer.testing import CliRunner

from tmsbot import robot as kin
from tmsbot.services.ik_solver.cli import kin_app

runner = CliRunner()
Q = [0.9, -1.68, -1.53, 1.65, -1.4, -0.6]


def _fk(args):
    result = runner.invoke(kin_app, ["fk", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_fk_prints_pose_with_negative_angles():
    out = _fk(["ur5", *map(str, Q)])
    T = kin.forward(Q, "ur5")
    np.testing.assert_allclose(out["T_base_flange"], T, atol=1e-15)
    np.testing.assert_allclose(out["position_m"], T[:3, 3], atol=1e-15)
    x, y, z, w = out["quaternion_xyzw"]
    assert abs(x * x + y * y + z * z + w * w - 1.0) < 1e-12
    # The quaternion is the rotation: R e_z = (2(xz + wy), 2(yz - wx), 1 - 2(x^2 + y^2)).
    np.testing.assert_allclose(
        [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], T[:3, 2], atol=1e-12
    )
    # "--" before the numbers works as well, and exponents parse.
    assert _fk(["ur5", "--", *map(str, Q)])["position_m"] == out["position_m"]
    assert _fk(["ur3", "0", "-1e-3", "0", "0", "0", "0"])["model"] == "ur3"


def test_ik_round_trip_and_nearest():
    pose = _fk(["ur10", *map(str, Q)])
    args = ["ik", "ur10", "--pose", *map(str, pose["position_m"] + pose["quaternion_xyzw"])]
    result = runner.invoke(kin_app, [*args, "--current", *map(str, Q)])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert len(out["solutions_rad"]) == 8
    np.testing.assert_allclose(out["nearest_rad"], Q, atol=1e-9)
    for q in out["solutions_rad"]:
        np.testing.assert_allclose(kin.forward(q, "ur10"), pose["T_base_flange"], atol=1e-9)
    # Without --current the pick is nearest to zeros.
    out = json.loads(runner.invoke(kin_app, args).stdout)
    assert out["current_rad"] == [0.0] * 6 and out["nearest_rad"] is not None


def test_ik_unreachable_exits_1_with_empty_solutions():
    result = runner.invoke(kin_app, ["ik", "ur5", "--pose", "2", "0", "0.3", "0", "0", "0", "1"])
    assert result.exit_code == 1
    out = json.loads(result.stdout)
    assert out["solutions_rad"] == [] and out["nearest_rad"] is None


def test_bad_input_exits_2_with_message():
    result = runner.invoke(kin_app, ["fk", "ur7", "0", "0", "0", "0", "0", "0"])
    assert result.exit_code == 2
    assert "unknown robot model 'ur7'; known: ur10, ur3, ur5" in result.stderr
    result = runner.invoke(kin_app, ["ik", "ur5", "--pose", "0.3", "0", "0.3", "0", "0", "0", "2"])
    assert result.exit_code == 2
    assert "quaternion must be unit length" in result.stderr
    result = runner.invoke(kin_app, ["fk", "ur5", "0", "0", "nan", "0", "0", "0"])
    assert result.exit_code == 2
    assert "q must be finite" in result.stderr
