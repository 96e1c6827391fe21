"""The whole mission in simulation, as a user runs it: ``tmsbot demo`` with every service its
own process, calibrating against the simulator (the loop uses the calibrator's result and the
head tracker's poses, never the truth), then judged by its own report.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from tmsbot.services.calibrator.result_file import load
from tmsbot.sim.world import T_BASE_CAM

from support import REPO

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "tmsbot.services.cli",
            "demo",
            "--duration",
            "25",
            "--out",
            str(out),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    return proc, out


def test_demo_completes_every_stage(demo_run):
    proc, out = demo_run
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for stage in (
        "calibrated:",
        "head tracked",
        "target taught",
        "on target: tracking",
        "tracking done",
    ):
        assert stage in proc.stdout, stage
    assert (out / "run.mcap").exists() and (out / "report.json").exists()
    assert {p.name for p in (out / "plots").iterdir()} >= {"latency.png", "errors.png"}


def test_calibration_over_the_bus_recovers_the_hidden_camera_pose(demo_run):
    _, out = demo_run
    result, _ = load(out / "calibration.json")
    E = np.linalg.inv(T_BASE_CAM) @ result.T_base_cam.to_matrix()
    error_mm = 1000 * np.linalg.norm(E[:3, 3])
    error_deg = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    assert error_mm <= 2.0 and error_deg <= 0.2, (error_mm, error_deg)


def coil_error(demo_run) -> dict:
    _, out = demo_run
    coil = json.loads((out / "report.json").read_text())["coil_error"]
    assert coil["n"] > 25 * 25, coil  # most frames of the tracking phase have truth
    return coil


def test_coil_meets_the_target_while_the_head_moves(demo_run):
    """The issue's target, with the calibrator's result and the tracker's poses (never the
    truth). ``random_smooth`` moves the head at up to ~12 mm/s and ~7 deg/s here (measured
    from the truth); 30 deg/s turns are the README's business (``sudden_turns``, 2 runs:
    0.65-0.71 mm / 0.44-0.45 deg, max 2.3-5.7 mm). Measured over runs: RMS 0.35-0.56 mm /
    0.21-0.29 deg, max 1.0-2.2 mm."""
    coil = coil_error(demo_run)
    assert coil["position"]["rms_mm"] <= 1.0, coil
    assert coil["orientation"]["rms_deg"] <= 0.5, coil
    assert coil["position"]["max_mm"] <= 3.0, coil


def test_the_coil_never_touches_the_head_and_nothing_crashed(demo_run):
    _, out = demo_run
    report = json.loads((out / "report.json").read_text())
    kinds = report["safety"]["by_kind"]
    assert "contact" not in kinds and "protective_stop" not in kinds, kinds
    assert report["coil_error"]["clearance_min_mm"] > 0
    assert report["tracking_states"].get("TRACKING", 0) > 20 * 25
    assert report["file"]["finished"] and report["invalid_total"] == 0
    # The head was really moving.
    assert report["demo"]["profile"] == "random_smooth" and report["demo"]["failure"] is None
