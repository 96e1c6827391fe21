"""Tests of services/recorder/navigation_report.py: the demo's navigation section from the
report's one pass over a small recording (the recorder's writer) with a known registration
error, the same figures as a second replay of the recording would give."""

from __future__ import annotations

import json

import numpy as np
from scipy.spatial.transform import Rotation

from tmsbot.schemas import CoilGoal, Header, HeadPose, Pose, SimTruth
from tmsbot.schemas.keys import key
from tmsbot.schemas.navigation import NavigationError, NavigationRegistration
from tmsbot.services.publisher_lock import token_key
from tmsbot.services.recorder.admission import LIVELINESS_TOPIC, liveliness_payload
from tmsbot.services.recorder.cli import report_file
from tmsbot.services.recorder.navigation_report import (
    TOPICS,
    NavigationCollector,
    navigation_report,
)
from tmsbot.services.recorder.reader import RecordingReader
from tmsbot.services.recorder.report_data import collect

MS = 1_000_000
T0 = 1_700_000_000_000_000_000
FRAME_NS = 33 * MS
REFERENCE_NS = T0 - 10**9
NAVIGATOR, FORGER = "EntityGlobalId { zid: 8444, eid: 3 }", "EntityGlobalId { zid: 7333, eid: 3 }"
#: The registration's error: the MRI 1 mm off along the head's x.
OFFSET_M = np.array([0.001, 0.0, 0.0])


def transform(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def write_recording(path, rng, n: int = 60) -> dict:
    """Head poses (the truth's own, TRACKING) and truth at 30 Hz, tracking goals in frames
    10..49, the navigator's error and one accepted registration 1 mm off at frame 5; a
    forged registration 50 mm off from a second session after it. Returns what was written."""
    from tmsbot.services.recorder.writer import McapRecordWriter

    T_head_mri_true = transform([0.1, -0.2, 0.05], [0.01, 0.02, -0.03])
    T_head_mri = T_head_mri_true.copy()
    T_head_mri[:3, 3] += OFFSET_M
    T_mri_coil = transform([np.pi, 0.0, 0.0], [0.0, 0.06, 0.08])
    coil_mm, coil_deg = rng.uniform(0.2, 1.5, n), rng.uniform(0.1, 0.8, n)
    target_mm = rng.uniform(0.1, 1.2, n)
    writer = McapRecordWriter(path)
    token = token_key("bench", "navigator", "8444")
    writer.write(LIVELINESS_TOPIC, liveliness_payload(token, True), T0 - 100 * MS)

    def registration(seq: int, stamp: int, T: np.ndarray) -> bytes:
        return NavigationRegistration(
            header=Header(stamp_ns=stamp, seq=seq, frame_id="head"), state="accepted",
            reference_stamp_ns=REFERENCE_NS, T_head_mri=Pose.from_matrix(T),
            T_mri_coil=Pose.from_matrix(T_mri_coil), surface_rms_mm=0.5, inlier_fraction=0.9,
            predicted_tre_target_mm=0.8, predicted_tre_coil_mm=0.6, frames=3, points=5000,
            duration_s=2.5, cloud_stamp_ns=T0 + 5 * FRAME_NS,
        ).to_json()  # fmt: skip

    for i in range(n):
        stamp = T0 + i * FRAME_NS
        T_cam_head = transform(rng.normal(0.0, 0.05, 3), [0.0, 0.0, 0.8] + rng.normal(0, 0.01, 3))
        pose = HeadPose(
            header=Header(stamp_ns=stamp, seq=i, frame_id="cam", source_stamp_ns=stamp),
            state="TRACKING", T_cam_head=Pose.from_matrix(T_cam_head),
            reference_stamp_ns=REFERENCE_NS,
        )  # fmt: skip
        writer.write(key("head_tracker/pose"), pose.to_json(), stamp + MS)
        eye = Pose.from_matrix(np.eye(4))
        truth = SimTruth(
            header=Header(stamp_ns=stamp, seq=i, frame_id="world"), T_base_head=eye,
            T_base_cam=eye, T_base_flange=eye, T_base_coil=eye,
            T_cam_head=Pose.from_matrix(T_cam_head), coil_error_mm=coil_mm[i],
            coil_error_deg=coil_deg[i], coil_clearance_mm=5.0,
        )  # fmt: skip
        writer.write(key("sim/truth/state"), truth.to_json(), stamp + MS)
        mode = "track" if 10 <= i < 50 else "approach"
        header = Header(stamp_ns=stamp, seq=i, frame_id="base", source_stamp_ns=stamp)
        goal = CoilGoal(header=header, T_base_coil=eye, T_flange_coil=eye, mode=mode)
        writer.write(key("motion_compensator/goal"), goal.to_json(), stamp + 2 * MS)
        error = NavigationError(
            header=Header(stamp_ns=stamp, seq=i, frame_id="head"),
            reference_stamp_ns=REFERENCE_NS, target_error_mm=target_mm[i], coil_error_mm=0.5,
            depth_offset_mm=0.1, angle_from_normal_deg=1.0, handle_angle_deg=1.0,
            on_target=bool(i % 4),
        )  # fmt: skip
        writer.write(key("navigator/error"), error.to_json(), stamp + 3 * MS, NAVIGATOR)
        if i == 5:
            name = key("navigator/registration")
            writer.write(name, registration(0, stamp, T_head_mri), stamp + 3 * MS, NAVIGATOR)
            forged = T_head_mri.copy()
            forged[:3, 3] += [0.05, 0.0, 0.0]
            writer.write(name, registration(1, stamp + MS, forged), stamp + 4 * MS, FORGER)
    writer.close()
    return {
        "T_head_mri_true": T_head_mri_true,
        "coil_mm": coil_mm[10:50],
        "coil_deg": coil_deg[10:50],
        "target_mm": target_mm[10:50],
        "on_target": [bool(i % 4) for i in range(10, 50)],
    }


def test_the_navigation_section_comes_from_the_reports_one_pass(tmp_path):
    written = write_recording(tmp_path / "run.mcap", np.random.default_rng(5))
    truth = tmp_path / "truth_average.json"
    truth.write_text(json.dumps({"T_head_mri": written["T_head_mri_true"].tolist()}))

    collector = NavigationCollector()
    report = report_file(tmp_path / "run.mcap", on_admitted=collector.passing)
    section = navigation_report(collector.taken, truth)

    # A second replay of the recording through the report's admission (what the section
    # did before it took the one pass's messages): the same messages, the same figures.
    wanted = tuple("/" + t for t in TOPICS)
    replayed: list[tuple[str, bytes]] = []
    reader = RecordingReader(tmp_path / "run.mcap")
    collect(
        ((m.key, m.log_time_ns, m.payload, m.publisher) for m in reader.messages()),
        on_admitted=lambda k, _t, p: replayed.append((k, p)) if k.endswith(wanted) else None,
    )
    assert collector.taken == replayed
    assert section == navigation_report(replayed, truth)

    # The forged registration never reached the section; the real one's 1 mm error did.
    assert report["admission"]["refused"] == {
        key("navigator/registration"): {"second_publisher": 1}
    }
    assert section["registrations"] == {"accepted": 1, "refused": 0, "slipped": 0}
    tre = section["tre_mm"]
    assert tre["n"] == 40  # the tracked poses from the first to the last tracking goal
    np.testing.assert_allclose(tre["tracking_rms"], 1.0, atol=1e-3)  # rounded to 1 um
    np.testing.assert_allclose(tre["registration_only"], 1.0, atol=1e-3)
    coil = section["coil_to_plan"]
    np.testing.assert_allclose(coil["rms_mm"], np.sqrt(np.mean(written["coil_mm"] ** 2)), atol=5e-4)
    np.testing.assert_allclose(coil["max_deg"], written["coil_deg"].max(), atol=5e-4)
    live = section["live_error"]
    assert live["n"] == 40
    np.testing.assert_allclose(
        live["target_error_rms_mm"], np.sqrt(np.mean(written["target_mm"] ** 2)), atol=5e-4
    )
    np.testing.assert_allclose(live["on_target_share"], np.mean(written["on_target"]), atol=5e-4)
    assert section["registration"]["tracked_to_accepted_s"] == round(5 * FRAME_NS / 1e9, 2)
