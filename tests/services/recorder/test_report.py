"""Tests of services/recorder/report.py on synthetic message lists."""

from __future__ import annotations

import json

import numpy as np

from tmsbot.schemas import (
    CoilGoal,
    DepthFrame,
    Header,
    HeadPose,
    Health,
    JointCommand,
    Pose,
    SafetyEvent,
    SimTruth,
)
from tmsbot.schemas.keys import key
from tmsbot.services.recorder.analyses import latency_stats, seq_gaps
from tmsbot.services.recorder.report import build_report
from tmsbot.services.recorder.report_data import collect
from tmsbot.services.recorder.targets import TARGET_P50_MS, TARGET_P99_MS

from support import random_T

MS = 1_000_000
SEC = 1000 * MS
T0 = 1_700_000_000_000_000_000


def header(seq: int, stamp: int, source: int = 0, sent: int = 0, frame: str = "cam") -> Header:
    return Header(stamp_ns=stamp, seq=seq, frame_id=frame, source_stamp_ns=source, sent_ns=sent)


def depth(seq: int, stamp: int, sent: int) -> bytes:
    return DepthFrame.from_array(
        header(seq, stamp, stamp, sent), np.zeros((4, 6), dtype=np.uint16)
    ).to_json()


def test_counts_rates_and_gaps_from_seq_jumps():
    # 30 Hz depth with seq 3 and 7..8 missing: gaps 1 + 2 = 3; one invalid payload.
    seqs = [0, 1, 2, 4, 5, 6, 9, 10]
    messages = [
        (key("camera/depth"), T0 + i * 33 * MS, depth(s, T0 + s * 33 * MS - 400 * MS, T0))
        for i, s in enumerate(seqs)
    ]
    messages.append((key("camera/depth"), T0 + 8 * 33 * MS, b'{"header": 3}'))
    messages.append(("other/thing", T0, b"not json"))
    report = build_report(messages)
    json.dumps(report)  # JSON-serialisable
    entry = report["keys"][key("camera/depth")]
    assert entry["count"] == 9
    assert entry["invalid"] == 1
    assert entry["gaps"] == 3
    assert entry["seq_resets"] == 0
    np.testing.assert_allclose(entry["rate_hz"], 1000 / 33, atol=1e-3)  # rounded to 3 digits
    np.testing.assert_allclose(entry["jitter_ms"], 0.0, atol=1e-9)
    assert report["keys"]["other/thing"]["registered"] is False
    assert report["n_messages"] == 10
    assert report["invalid_total"] == 1


def test_seq_gaps_counts_resets():
    assert seq_gaps([0, 1, 5, 6]) == (3, 0)
    assert seq_gaps([3, 4, 0, 1]) == (0, 1)
    assert seq_gaps([7]) == (0, 0)


def chain_messages(rng: np.random.Generator, n: int = 200):
    """Depth -> pose -> goal -> command for n frames with known random hop delays (ns)."""
    hops = rng.uniform(1, 8, size=(n, 3)) * MS
    messages, e2e, hop_pose = [], [], []
    for i in range(n):
        stamp = T0 + i * 33 * MS
        sent_depth = stamp + 2 * MS
        sent_pose = int(sent_depth + hops[i, 0])
        sent_goal = int(sent_pose + hops[i, 1])
        sent_cmd = int(sent_goal + hops[i, 2])
        T = np.eye(4)
        messages.append((key("camera/depth"), sent_depth, depth(i, stamp, sent_depth)))
        pose = HeadPose(
            header=header(i, stamp, stamp, sent_pose),
            state="TRACKING",
            T_cam_head=Pose.from_matrix(T),
        )
        messages.append((key("head_tracker/pose"), sent_pose, pose.to_json()))
        goal = CoilGoal(
            header=header(i, stamp, stamp, sent_goal, "base"),
            T_base_coil=Pose.from_matrix(T),
            T_flange_coil=Pose.from_matrix(T),
        )
        messages.append((key("motion_compensator/goal"), sent_goal, goal.to_json()))
        command = JointCommand(
            header=header(i, stamp, stamp, sent_cmd, "base"),
            status="ok",
            position_rad=(0.0,) * 6,
        )
        messages.append((key("ik_solver/joint_command"), sent_cmd, command.to_json()))
        e2e.append((sent_cmd - stamp) / MS)
        hop_pose.append((sent_pose - sent_depth) / MS)
    return messages, np.asarray(e2e), np.asarray(hop_pose)


def test_latency_percentiles_match_numpy():
    rng = np.random.default_rng(1)
    messages, e2e, hop_pose = chain_messages(rng)
    report = build_report(messages)
    latency = report["latency"]
    end = latency["end_to_end"]
    assert end["n"] == len(e2e)
    for q, name in [(50, "p50_ms"), (95, "p95_ms"), (99, "p99_ms")]:
        np.testing.assert_allclose(end[name], np.percentile(e2e, q), atol=1e-3)
    np.testing.assert_allclose(end["max_ms"], e2e.max(), atol=1e-3)
    hop = latency["stages"]["camera/depth -> head_tracker/pose"]
    np.testing.assert_allclose(hop["p50_ms"], np.percentile(hop_pose, 50), atol=1e-3)
    wanted = np.percentile(e2e, 50) <= TARGET_P50_MS and np.percentile(e2e, 99) <= TARGET_P99_MS
    assert end["meets_target"] is bool(wanted)
    assert end["target_p50_ms"] == TARGET_P50_MS and end["target_p99_ms"] == TARGET_P99_MS
    assert latency["to_servo"]["n"] == 0
    assert latency["stages"]["ik_solver/joint_command -> robot_driver/servo"]["n"] == 0
    assert report["tracking_states"] == {"TRACKING": len(e2e)}


def test_latency_ignores_messages_without_source_stamp():
    command = JointCommand(header=header(0, T0, 0, T0 + 5 * MS, "base"), status="hold").to_json()
    report = build_report([(key("ik_solver/joint_command"), T0, command)])
    assert report["latency"]["end_to_end"]["n"] == 0
    assert report["latency"]["end_to_end"]["meets_target"] is None


def test_latency_stats_rejects_nothing_and_handles_empty():
    assert latency_stats(np.zeros(0))["n"] == 0
    stats = latency_stats(np.array([1.0, 2.0, 3.0]))
    assert stats["p50_ms"] == 2.0 and stats["max_ms"] == 3.0


def truth_message(seq: int, stamp: int, T_cam_head, T_base_coil, err_mm=None, err_deg=None):
    eye = Pose.from_matrix(np.eye(4))
    return SimTruth(
        header=header(seq, stamp, stamp, stamp, "world"),
        T_base_head=eye,
        T_base_cam=eye,
        T_base_flange=eye,
        T_base_coil=Pose.from_matrix(T_base_coil),
        T_cam_head=Pose.from_matrix(T_cam_head),
        coil_error_mm=err_mm,
        coil_error_deg=err_deg,
        coil_clearance_mm=5.0,
    ).to_json()


def test_head_error_is_zero_for_track_equal_truth_up_to_constant_offset():
    rng = np.random.default_rng(2)
    X = random_T(rng, scale_m=0.1)  # the tracker's head frame sits X away from the simulator's
    messages = []
    for i in range(50):
        stamp = T0 + i * 33 * MS
        T_true = random_T(rng, scale_m=0.3)
        messages.append((key("sim/truth/state"), stamp, truth_message(i, stamp, T_true, np.eye(4))))
        pose = HeadPose(
            header=header(i, stamp, stamp, stamp + MS),
            state="TRACKING" if i % 10 else "LOST",
            T_cam_head=Pose.from_matrix(T_true @ X) if i % 10 else None,
        )
        messages.append((key("head_tracker/pose"), stamp + MS, pose.to_json()))
    report = build_report(messages)
    head = report["head_error"]
    assert head["n"] == 45
    assert head["position"]["max_mm"] < 1e-6
    assert head["orientation"]["max_deg"] < 1e-4  # arccos near 1 limits this to ~1e-5 deg
    assert head["match_dt_ms_max"] == 0.0
    assert report["tracking_states"] == {"LOST": 5, "TRACKING": 45}


def test_head_error_measures_a_known_perturbation():
    rng = np.random.default_rng(3)
    messages = []
    for i in range(20):
        stamp = T0 + i * 33 * MS
        T_true = random_T(rng, scale_m=0.3)
        T_track = T_true.copy()
        if i == 10:  # 2 mm off along the head's x axis, at the nearest truth 1 ms away
            T_track = T_true @ np.array(
                [[1, 0, 0, 0.002], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]
            )
        messages.append((key("sim/truth/state"), stamp, truth_message(i, stamp, T_true, np.eye(4))))
        pose = HeadPose(
            header=header(i, stamp + MS, stamp, stamp),
            state="TRACKING",
            T_cam_head=Pose.from_matrix(T_track),
        )
        messages.append((key("head_tracker/pose"), stamp, pose.to_json()))
    head = build_report(messages)["head_error"]
    np.testing.assert_allclose(head["position"]["max_mm"], 2.0, atol=1e-6)
    np.testing.assert_allclose(head["position"]["rms_mm"], np.sqrt(4.0 / 20), atol=1e-4)
    np.testing.assert_allclose(head["match_dt_ms_max"], 1.0, atol=1e-9)


def test_coil_error_stats_only_inside_the_tracking_window():
    rng = np.random.default_rng(4)
    errors = rng.uniform(0, 2, size=60)
    messages = []
    for i in range(60):
        stamp = T0 + i * 33 * MS
        messages.append(
            (
                key("sim/truth/state"),
                stamp,
                truth_message(i, stamp, np.eye(4), np.eye(4), errors[i], errors[i] / 2),
            )
        )
        mode = "track" if 10 <= i <= 49 else "approach"
        goal = CoilGoal(
            header=header(i, stamp, stamp, stamp, "base"),
            T_base_coil=Pose.from_matrix(np.eye(4)),
            T_flange_coil=Pose.from_matrix(np.eye(4)),
            mode=mode,
        )
        messages.append((key("motion_compensator/goal"), stamp + MS, goal.to_json()))
    coil = build_report(messages)["coil_error"]
    inside = errors[10:50]
    assert coil["n"] == 40
    np.testing.assert_allclose(coil["position"]["rms_mm"], np.sqrt(np.mean(inside**2)), atol=1e-4)
    np.testing.assert_allclose(coil["position"]["p95_mm"], np.percentile(inside, 95), atol=1e-4)
    np.testing.assert_allclose(coil["orientation"]["max_deg"], inside.max() / 2, atol=1e-4)
    assert coil["clearance_min_mm"] == 5.0


def test_safety_events_counted_by_kind():
    messages = []
    for i, (name, kind, action) in enumerate(
        [
            ("motion_compensator/safety", "lost", "hold"),
            ("motion_compensator/safety", "lost", "hold"),
            ("robot_driver/safety", "estop", "stop"),
        ]
    ):
        event = SafetyEvent(
            header=header(i, T0, frame="none"), source="x", kind=kind, action=action
        )
        messages.append((key(name), T0 + i, event.to_json()))
    safety = build_report(messages)["safety"]
    assert safety == {
        "total": 3,
        "by_kind": {"estop": 1, "lost": 2},
        "by_key": {"motion_compensator/safety": 2, "robot_driver/safety": 1},
    }


def test_plots_are_written(tmp_path):
    from tmsbot.services.recorder.plots import write_plots

    messages, _, _ = chain_messages(np.random.default_rng(5), n=30)
    paths = write_plots(collect(messages), tmp_path)
    assert [p.name for p in paths] == ["motion.png", "errors.png", "latency.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    from tmsbot.services.recorder.plots import write_html

    html = write_html(build_report(messages), paths, tmp_path / "report.html")
    text = html.read_text()
    assert text.count("data:image/png;base64,") == 3 and "coil error RMS" in text


def test_end_to_end_counts_the_tracked_frames_only():
    """Approach goals come from a timer with the newest frame's stamp: kept out of the headline."""
    rng = np.random.default_rng(2)
    messages, e2e, _ = chain_messages(rng, n=40)
    # Re-label the first 10 frames' goals as approach moves.
    relabelled = []
    for k, t, payload in messages:
        if k == key("motion_compensator/goal"):
            goal = CoilGoal.from_json(payload)
            if goal.header.seq < 10:
                goal = goal.model_copy(update={"mode": "approach"})
                payload = goal.to_json()
        relabelled.append((k, t, payload))
    latency = build_report(relabelled)["latency"]
    assert latency["end_to_end"]["n"] == 30
    np.testing.assert_allclose(
        latency["end_to_end"]["p50_ms"], np.percentile(e2e[10:], 50), atol=1e-3
    )
    assert latency["end_to_end_all_goals"]["n"] == 40
    np.testing.assert_allclose(latency["end_to_end_all_goals"]["max_ms"], e2e.max(), atol=1e-3)


def offset_T(x_mm: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x_mm / 1e3
    return T


def test_head_error_with_two_references_first_frame_and_fitted_offsets():
    """Two references, each its own head frame (X1, X2). The second reference's first frame is
    1 mm off: the first-frame figure carries that 1 mm into every frame of the reference, the
    fitted one removes it; a LOST pose inside the tracking phase is counted as such."""
    rng = np.random.default_rng(7)
    X = {1: random_T(rng, scale_m=0.1), 2: random_T(rng, scale_m=0.1)}
    messages = []
    for i in range(40):
        stamp = T0 + i * 33 * MS
        T_true = random_T(rng, scale_m=0.3)
        messages.append((key("sim/truth/state"), stamp, truth_message(i, stamp, T_true, np.eye(4))))
        reference = 1 if i < 20 else 2
        T_track = T_true @ X[reference]
        if i == 20:  # the frame the second reference's offset is taken at
            T_track = T_track @ offset_T(1.0)
        state = "LOST" if i == 30 else "TRACKING"
        pose = HeadPose(
            header=header(i, stamp, stamp, stamp + MS),
            state=state,
            T_cam_head=Pose.from_matrix(T_track) if state == "TRACKING" else None,
            reference_stamp_ns=T0 + reference,
        )
        messages.append((key("head_tracker/pose"), stamp + MS, pose.to_json()))
        goal = CoilGoal(
            header=header(i, stamp, stamp, stamp, "base"),
            T_base_coil=Pose.from_matrix(np.eye(4)),
            T_flange_coil=Pose.from_matrix(np.eye(4)),
            mode="track" if i >= 25 else "approach",
        )
        messages.append((key("motion_compensator/goal"), stamp + MS, goal.to_json()))
    head = build_report(messages)["head_error"]
    assert head["references"] == 2 and head["n"] == 39
    assert "first tracked frame" in head["offset"]
    # First-frame offset: 19 frames of the second reference (all but its first, and minus the
    # LOST one) are 1 mm off; the first reference is exact.
    np.testing.assert_allclose(head["position"]["max_mm"], 1.0, atol=1e-6)
    np.testing.assert_allclose(head["position"]["rms_mm"], np.sqrt(18 / 39), atol=1e-4)
    # Fitted offset: the mean offset of the second reference moves 1/19 mm toward the bad frame.
    fitted = head["fitted_offset"]["position"]
    assert fitted["max_mm"] < 1.0
    np.testing.assert_allclose(fitted["max_mm"], 18 / 19, atol=1e-4)
    assert fitted["rms_mm"] < head["position"]["rms_mm"]
    assert head["tracking_phase"] == {
        "poses": 15,
        "TRACKING": 14,
        "LOST": 1,
        "INITIALISING": 0,
        "not_tracking_fraction": round(1 / 15, 4),
    }


def test_phases_from_goal_modes():
    messages = []
    for i in range(30):
        stamp = T0 + i * 100 * MS
        mode = "approach" if i < 10 else "track"
        goal = CoilGoal(
            header=header(i, stamp, stamp, stamp, "base"),
            T_base_coil=Pose.from_matrix(np.eye(4)),
            T_flange_coil=Pose.from_matrix(np.eye(4)),
            mode=mode,
        )
        messages.append((key("motion_compensator/goal"), stamp, goal.to_json()))
    phases = build_report(messages)["phases"]
    assert [(p["name"], p["start_s"], p["end_s"]) for p in phases] == [
        ("approach", 0.0, 0.9),
        ("track", 1.0, 2.9),
    ]


def test_camera_relay_hop_and_its_own_share_from_heartbeats():
    """The relay hop is sim/depth -> camera/depth for the same frame stamp; the camera's own
    share (receive -> publish) comes from its heartbeats: median p50, worst p99."""
    rng = np.random.default_rng(4)
    messages, _, _ = chain_messages(rng, n=50)
    relay = rng.uniform(0.2, 1.5, 50) * MS
    for i in range(50):
        stamp = T0 + i * 33 * MS
        sent_sim = int(stamp + 2 * MS - relay[i])  # camera/depth was sent at stamp + 2 ms
        frame = DepthFrame.from_array(
            header(i, stamp, stamp, sent_sim), np.zeros((4, 6), dtype=np.uint16)
        )
        messages.append((key("sim/depth"), sent_sim, frame.to_json()))
    for i, (p50, p99) in enumerate([(0.3, 0.9), (0.5, 2.0), (0.4, 1.1)]):
        beat = Health(
            header=header(i, T0 + i * SEC, sent=T0 + i * SEC, frame="none"),
            service="camera",
            pid=1,
            state="running",
            uptime_s=float(i),
            detail={"relay_p50_ms": str(p50), "relay_p99_ms": str(p99)},
        )
        messages.append((key("camera/health"), T0 + i * SEC, beat.to_json()))
    latency = build_report(messages)["latency"]
    hop = latency["stages"]["sim/depth -> camera/depth"]
    assert hop["n"] == 50
    np.testing.assert_allclose(hop["p50_ms"], np.percentile(relay / MS, 50), atol=1e-3)
    assert latency["camera_relay_own"] == {"n_heartbeats": 3, "p50_ms": 0.4, "p99_ms_worst": 2.0}
    # Without sim/depth or heartbeats (a real camera): no relay row, no figures.
    plain = build_report(chain_messages(rng, n=5)[0])["latency"]
    assert "sim/depth -> camera/depth" not in plain["stages"]
    assert plain["camera_relay_own"]["p50_ms"] is None
