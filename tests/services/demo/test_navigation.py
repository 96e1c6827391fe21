"""Tests of services/demo/navigation.py: the plan's files and settings, and ``tmsbot demo
--mri example`` end to end (the navigator registers the shipped MRI to the simulator's head
with hair, the compensator goes to the plan, the report scores it against the truth)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tmsbot.services.calibrator.result_file import PosePairs, save
from tmsbot.services.demo.navigation import DATA, navigation_sets, plan_files
from tmsbot.sim.world import T_BASE_CAM

from support import REPO, fixed_calibration


def test_the_example_plan_is_shipped_and_other_heads_get_theirs_made(tmp_path):
    shipped = plan_files("example", None, {}, tmp_path)
    assert shipped.mri == DATA / "t1_average.nii.gz" and shipped.truth.is_file()
    assert shipped.mri.stat().st_size < 300_000  # small: noise-free, 2 mm
    made = plan_files(None, None, {"sim": ["head=small_round"]}, tmp_path)
    assert made.mri.parent == tmp_path / "plan" and made.mri.is_file()
    truth = json.loads(made.truth.read_text())
    assert truth["head"] == "small_round" and np.shape(truth["T_head_mri"]) == (4, 4)
    again = plan_files(None, None, {"sim": ["head=small_round"]}, tmp_path)
    assert again == made  # made once a run
    given = plan_files(shipped.mri, shipped.target, {}, tmp_path)
    assert given.truth == shipped.truth  # found beside the MRI it names
    with pytest.raises(ValueError, match="go together"):
        plan_files(shipped.mri, None, {}, tmp_path)
    sets = navigation_sets(shipped)
    assert "target_source=navigator" in sets["motion-compensator"]
    assert f"mri_truth_file={shipped.truth}" in sets["sim"] and "hair=true" in sets["sim"]


@pytest.mark.e2e
@pytest.mark.slow
def test_demo_on_the_example_plan_reaches_the_planned_target(tmp_path):
    calibration = save(
        tmp_path / "calibration.json",
        fixed_calibration(T_BASE_CAM),
        PosePairs(np.eye(4)[None], np.eye(4)[None]),
    )
    out = tmp_path / "run"
    args = [
        sys.executable, "-m", "tmsbot.services.cli", "demo", "--mri", "example",
        "--duration", "10", "--profile", "random_smooth", "--keep-going", "--open",
        "--out", str(out), "--calibration", str(calibration),
    ]  # fmt: skip
    done = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "registered the MRI without a human" in done.stdout
    nav = json.loads((out / "report.json").read_text())["navigation"]
    assert nav["registrations"]["accepted"] >= 1 and nav["registrations"]["slipped"] == 0
    # The real error against the simulator's truth, through every tracked head pose.
    assert nav["tre_mm"]["n"] > 100 and nav["tre_mm"]["tracking_rms"] < 2.0
    assert nav["coil_to_plan"]["against"] == "the simulator's target at the plan"
    assert nav["coil_to_plan"]["rms_mm"] < 1.5 and nav["coil_to_plan"]["rms_deg"] < 2.0
    assert nav["registration"]["fit_s"] < 30.0  # said in the report; the bench times it
