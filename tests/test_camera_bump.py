"""A knocked camera during tracking, end to end: ``tmsbot demo`` in the clinic with the
simulated camera knocked by 2 mm / 0.2 deg (``sim.camera_bump_at_s``) while the coil is on a
still head. The head tracker's camera watch must flag it within 0.5 s, the compensator hold
the loop with a ``camera_moved`` safety event, and the coil never follow the head's apparent
motion (5 mm at the head) by more than 1 mm.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from tmsbot.schemas import HeadPose, SimTruth
from tmsbot.services.calibrator.result_file import PosePairs, save
from tmsbot.services.recorder.reader import RecordingReader
from tmsbot.sim.world import T_BASE_CAM

from support import REPO, fixed_calibration

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

BUMP_AFTER_S = 4.0


@pytest.fixture(scope="module")
def bumped_run(tmp_path_factory):
    """The demo (clinic, nominal noise, still head, 10 s of tracking) with the camera knocked
    4 s into tracking; a calibration that is exact before the knock (the camera's true pose)."""
    folder = tmp_path_factory.mktemp("bump")
    out = folder / "run"  # the demo's own folder: it clears it
    calibration = save(
        folder / "calibration.json",
        fixed_calibration(T_BASE_CAM),
        PosePairs(np.eye(4)[None], np.eye(4)[None]),
    )
    args = [
        sys.executable, "-m", "tmsbot.services.cli", "demo", "--duration", "10",
        "--profile", "still", "--keep-going", "--out", str(out),
        "--calibration", str(calibration),
        "--set", "sim.scene=clinic", "--set", "sim.noise=nominal",
        "--set", f"sim.camera_bump_at_s={BUMP_AFTER_S}",
    ]  # fmt: skip
    done = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=240)
    return done, out


def _recorded(out):
    truth, poses = [], []
    for m in RecordingReader(out / "run.mcap").messages():
        if m.key.endswith("/sim/truth/state"):
            t = SimTruth.model_validate_json(m.payload)
            truth.append((t.header.stamp_ns, t.T_base_cam.to_matrix(), t.T_base_coil.to_matrix()))
        elif m.key.endswith("/head_tracker/pose"):
            p = HeadPose.model_validate_json(m.payload)
            T = None if p.T_cam_head is None else p.T_cam_head.to_matrix()
            poses.append((p.header.stamp_ns, p.camera_moved, T))
    return sorted(truth, key=lambda r: r[0]), sorted(poses, key=lambda r: r[0])


def test_a_knocked_camera_is_flagged_within_half_a_second_and_the_coil_holds(bumped_run):
    done, out = bumped_run
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    truth, poses = _recorded(out)
    cam0 = truth[0][1]
    moved = [
        k for k, (_, T, _) in enumerate(truth) if np.linalg.norm(T[:3, 3] - cam0[:3, 3]) > 1e-3
    ]
    if not moved:  # say whether the knock happened and the recording lost it
        logged = any("event=camera_bump" in f.read_text() for f in (out / "logs").glob("sim*"))
        killed = "process_kill process=recorder" in done.stdout + done.stderr
        pytest.fail(
            f"no knock in {len(truth)} recorded truth messages; the simulator logged one: "
            f"{logged}; the recorder was killed at the stop (its last chunks lost): {killed}"
        )
    k_bump = moved[0]
    t_bump = truth[k_bump][0]
    # The knock is of the size asked for (2 mm at the camera).
    np.testing.assert_allclose(
        np.linalg.norm(truth[k_bump][1][:3, 3] - cam0[:3, 3]), 0.002, atol=1e-6
    )
    # No flag while the camera stood still, the flag within 0.5 s of the knock, and kept.
    before = [p for p in poses if p[0] < t_bump]
    after = [p for p in poses if p[0] >= t_bump]
    assert not any(flag for _, flag, _ in before)
    flagged = [s for s, flag, _ in after if flag]
    assert flagged, "the knock was never flagged"
    delay_s = (flagged[0] - t_bump) / 1e9
    assert delay_s <= 0.5, f"flagged {delay_s:.2f} s after the knock"
    assert all(flag for s, flag, _ in after if s >= flagged[0])
    # The head appears to move (what a tracker alone would have the coil follow) ...
    tracked = [(s, T) for s, _, T in poses if T is not None]
    T_before = [T for s, T in tracked if s < t_bump][-1]
    T_after = [T for s, T in tracked if s > flagged[0]][-1]
    apparent_mm = 1e3 * np.linalg.norm(T_after[:3, 3] - T_before[:3, 3])
    assert apparent_mm > 2.5
    # ... and the coil does not: within 1 mm of where it was at the knock, to the end.
    coil0 = truth[k_bump][2][:3, 3]
    drift_mm = max(1e3 * np.linalg.norm(T[:3, 3] - coil0) for _, _, T in truth[k_bump:])
    assert drift_mm <= 1.0, f"the coil moved {drift_mm:.2f} mm after the knock"
    report = json.loads((out / "report.json").read_text())
    kinds = report["safety"]["by_kind"]
    assert kinds.get("camera_moved", 0) >= 1, kinds
    assert kinds.get("contact", 0) == 0 and kinds.get("protective_stop", 0) == 0
