"""``tmsbot plan`` through the real CLI app: a plan printed, a refusal with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from tmsbot.services.cli import app

FIXTURES = Path(__file__).parent / "fixtures"
runner = CliRunner()


def test_plan_prints_the_checked_target(tmp_path, c3):
    out = tmp_path / "plan.json"
    msh, mrk = FIXTURES / "ernie_tiny.msh", FIXTURES / "ant_targets.mrk"
    result = runner.invoke(app, ["plan", str(msh), str(mrk), "--out", str(out)])
    assert result.exit_code == 0, result.output
    plan = json.loads(result.stdout)
    assert plan["head_model"]["triangles"] == 320
    assert "too coarse" in plan["head_model"]["face"]["usable_for_registration"]
    (t,) = plan["targets"]
    assert t["name"] == "C3" and t["checks"]["side"] == "left"
    np.testing.assert_allclose(t["matsimnibs"], c3, atol=1e-9)
    np.testing.assert_allclose(t["cortex_20mm_below"], c3[:3, 3] + 20.0 * c3[:3, 2], atol=0.01)
    written = json.loads(out.read_text())["targets"][0]["matsimnibs"]
    np.testing.assert_allclose(written, c3, atol=1e-9)


def test_plan_refuses_the_other_hemisphere_and_writes_nothing(tmp_path):
    out = tmp_path / "plan.json"
    msh, txt = FIXTURES / "ernie_tiny.msh", FIXTURES / "brainsight_targets.txt"
    result = runner.invoke(app, ["plan", str(msh), str(txt), "--side", "right", "--out", str(out)])
    assert result.exit_code == 2
    assert "declared on the right hemisphere" in result.stderr
    assert not out.exists()


def test_plan_from_a_t1_and_a_cortical_point(tmp_path):
    from tmsbot.sim.mri_phantom import t1_phantom

    nii = t1_phantom(voxel_mm=3.0).save(tmp_path / "T1.nii.gz")
    args = ["plan", str(nii), "--cortex", "-45,10,85", "--handle", "0,-1,0", "--side", "left"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    plan = json.loads(result.stdout)
    assert plan["head_model"]["face"]["has_nose"] is True
    (t,) = plan["targets"]
    assert t["checks"]["side"] == "left" and t["checks"]["normal_angle_deg"] < 10.0
    result = runner.invoke(app, ["plan", str(nii), "--cortex", "-45,10"])
    assert result.exit_code == 2


def test_plan_reads_its_defaults_from_the_environment(monkeypatch):
    monkeypatch.setenv("TMSBOT_NAVIGATOR_HEAD_MODEL", str(FIXTURES / "ernie_tiny.msh"))
    monkeypatch.setenv("TMSBOT_NAVIGATOR_TARGET_FILE", str(FIXTURES / "matsimnibs_c3.csv"))
    monkeypatch.setenv("TMSBOT_NAVIGATOR_EXPECTED_SIDE", "right")
    result = runner.invoke(app, ["plan"])
    assert result.exit_code == 2  # the C3 file's target is on the left
    assert "declared on the right hemisphere" in result.stderr
    monkeypatch.setenv("TMSBOT_NAVIGATOR_EXPECTED_SIDE", "left")
    result = runner.invoke(app, ["plan"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["targets"][0]["checks"]["side"] == "left"
    monkeypatch.delenv("TMSBOT_NAVIGATOR_HEAD_MODEL")
    result = runner.invoke(app, ["plan"])
    assert result.exit_code == 2 and "no head model" in result.stderr
