"""Tests of services/calibrator/cli.py: `solve` and `show` on a synthetic pairs file."""

import json

import numpy as np
from typer.testing import CliRunner

from tmsbot.schemas.geometry import invert
from tmsbot.services.calibrator import result_file
from tmsbot.services.calibrator.cli import calibrate_app

from support import synthetic_pairs

runner = CliRunner()


def _stdout_json(result):
    return json.loads(result.stdout[result.stdout.index("{") :])


def test_solve_and_show(tmp_path):
    M, N, X, Y = synthetic_pairs(n=30, seed=4)
    pairs_path = result_file.save_pairs(tmp_path / "run.pairs.json", result_file.PosePairs(M, N))
    out = tmp_path / "cal.json"
    res = runner.invoke(
        calibrate_app, ["solve", str(pairs_path), "--out", str(out), "--robot-id", "ur5-a"]
    )
    assert res.exit_code == 0, res.output
    summary = _stdout_json(res)
    np.testing.assert_allclose(summary["T_base_cam"]["position_m"], Y[:3, 3], atol=0.5e-3)
    assert summary["n_poses"] == 30 and summary["robot_id"] == "ur5-a"
    assert summary["warning"] is None  # 0.3 mm noise on +-40 deg poses meets 1 mm / 0.1 deg
    assert "predicted base->camera 1-sigma" in res.stderr

    shown = runner.invoke(calibrate_app, ["show", str(out)])
    assert shown.exit_code == 0, shown.output
    again = _stdout_json(shown)
    assert again["T_base_cam"] == summary["T_base_cam"]
    assert again["pairs"] == 30


def test_solve_warns_when_the_pose_set_is_too_narrow(tmp_path):
    M, N, _, _ = synthetic_pairs(n=30, seed=4)
    path = result_file.save_pairs(tmp_path / "p.json", result_file.PosePairs(M, N))
    res = runner.invoke(calibrate_app, ["solve", str(path), "--want-mm", "0.01"])
    assert res.exit_code == 0, res.output
    assert "pose set too narrow" in _stdout_json(res)["warning"]
    assert "WARNING: pose set too narrow" in res.stderr


def test_solve_and_show_fail_with_reasons(tmp_path):
    M, N, _, _ = synthetic_pairs(n=10)
    # poses mis-paired (N in reverse order): no X, Y explains them
    path = result_file.save_pairs(tmp_path / "bad.json", result_file.PosePairs(M, N[::-1]))
    res = runner.invoke(calibrate_app, ["solve", str(path)])
    assert res.exit_code == 1
    assert "inconsistent" in res.stderr
    res = runner.invoke(calibrate_app, ["show", str(tmp_path / "missing.json")])
    assert res.exit_code == 1 and "cannot read" in res.stderr


def test_solve_from_pose_files_in_two_forms(tmp_path):
    """A robot file in mm as UR prints it, a camera file as OpenCV YAML: solved on all poses."""
    from tmsbot.services.calibrator import pose_files

    M, N, X, Y = synthetic_pairs(n=30, seed=5)
    robot = pose_files.write_poses(tmp_path / "robot.txt", M, "ur", units="mm")
    camera = pose_files.write_poses(tmp_path / "camera.yml", N, "opencv")
    args = ["solve", "--robot", str(robot), "--camera", str(camera), "--robot-units", "mm"]
    res = runner.invoke(calibrate_app, args)
    assert res.exit_code == 0, res.output
    summary = _stdout_json(res)
    np.testing.assert_allclose(summary["T_base_cam"]["position_m"], Y[:3, 3], atol=0.5e-3)
    assert summary["n_poses"] == 30 and summary["train"]["n"] == 30 and summary["test"]["n"] == 30
    assert summary["heldout_folds"] == 5 and summary["outlier_poses"] == []
    # the robot file given as T_flange_base: refused with the direction named, then solved
    inverted = pose_files.write_poses(tmp_path / "flange_base.txt", invert(M), "rows16")
    args = ["solve", "--robot", str(inverted), "--camera", str(camera)]
    res = runner.invoke(calibrate_app, args)
    assert res.exit_code == 1 and "other direction" in res.stderr
    res = runner.invoke(calibrate_app, [*args, "--invert-robot"])
    assert res.exit_code == 0, res.output
    np.testing.assert_allclose(_stdout_json(res)["T_base_cam"]["position_m"], Y[:3, 3], atol=0.5e-3)
    res = runner.invoke(calibrate_app, ["solve", "--robot", str(robot)])
    assert res.exit_code != 0
