"""Tests of services/recorder/admission.py through the report: a recording replayed through the
bus's admission (synthetic messages with publishers and liveliness changes, as recorded)."""

from __future__ import annotations

import numpy as np

from tmsbot.schemas import CoilGoal, Header, Pose, SimTruth
from tmsbot.schemas.keys import key
from tmsbot.services.publisher_lock import token_key
from tmsbot.services.recorder.admission import LIVELINESS_TOPIC, liveliness_payload
from tmsbot.services.recorder.report import build_report
from tmsbot.services.recorder.targets import CONTESTED, check_targets

MS = 1_000_000
T0 = 1_700_000_000_000_000_000
SIM, MC, FORGER = "5111", "6222", "7333"


def source(zid: str, eid: int = 3) -> str:
    """A publisher as the recorder names it (``str(EntityGlobalId)``)."""
    return f"EntityGlobalId {{ zid: {zid}, eid: {eid} }}"


def token(chunk: str, zid: str, alive: bool, t_ns: int) -> tuple:
    return (LIVELINESS_TOPIC, t_ns, liveliness_payload(token_key("bench", chunk, zid), alive), "")


def truth(seq: int, stamp: int, err_mm: float) -> bytes:
    eye = Pose.from_matrix(np.eye(4))
    return SimTruth(
        header=Header(stamp_ns=stamp, seq=seq, frame_id="world"),
        T_base_head=eye,
        T_base_cam=eye,
        T_base_flange=eye,
        T_base_coil=eye,
        T_cam_head=eye,
        coil_error_mm=err_mm,
        coil_error_deg=err_mm / 10,
        coil_clearance_mm=5.0,
    ).to_json()


def goal(seq: int, stamp: int, mode: str) -> bytes:
    eye = Pose.from_matrix(np.eye(4))
    header = Header(stamp_ns=stamp, seq=seq, frame_id="base", source_stamp_ns=stamp)
    return CoilGoal(header=header, T_base_coil=eye, T_flange_coil=eye, mode=mode).to_json()


def run(n: int = 90, rng=None) -> tuple[list[tuple], np.ndarray]:
    """A quiet run: tokens of the sim and the compensator, truth at 30 Hz, tracking in
    frames 20..69, and the coil errors the truth said."""
    rng = rng or np.random.default_rng(7)
    errors = rng.uniform(0.1, 0.9, size=n)
    messages = [token("sim", SIM, True, T0 - 100 * MS), token("motion_compensator", MC, True, T0)]
    for i in range(n):
        stamp = T0 + i * 33 * MS
        messages.append(
            (key("sim/truth/state"), stamp + MS, truth(i, stamp, errors[i]), source(SIM))
        )
        mode = "track" if 20 <= i < 70 else "approach"
        goal_message = goal(i, stamp, mode)
        messages.append((key("motion_compensator/goal"), stamp + 2 * MS, goal_message, source(MC)))
    return messages, errors


def forged(messages: list[tuple], zid: str = FORGER, every: int = 3) -> list[tuple]:
    """Every ``every``-th message followed by a valid forgery from session ``zid``: a truth
    of 50 mm error and a tracking goal stamped far outside the tracking phase."""
    out = []
    for i, item in enumerate(messages):
        out.append(item)
        key_expr, log_ns = item[0], item[1]
        if i % every or key_expr == LIVELINESS_TOPIC:
            continue
        stamp = log_ns - 3 * MS
        if key_expr.endswith("sim/truth/state"):
            out.append((key_expr, log_ns + 1, truth(10**6 + i, stamp, 50.0), source(zid)))
        else:
            out.append((key_expr, log_ns + 1, goal(10**6 + i, stamp - 10**9, "track"), source(zid)))
    return out


def test_forged_messages_from_a_second_session_never_reach_the_figures():
    quiet_messages, errors = run()
    quiet = build_report(quiet_messages)
    flooded_messages = forged(quiet_messages)
    n_forged = len(flooded_messages) - len(quiet_messages)
    flooded = build_report(flooded_messages)
    inside = errors[20:70]
    for report in (quiet, flooded):
        coil = report["coil_error"]
        assert coil["n"] == 50
        np.testing.assert_allclose(
            coil["position"]["rms_mm"], np.sqrt(np.mean(inside**2)), atol=1e-4
        )
        assert coil["window_ns"] == [T0 + 20 * 33 * MS, T0 + 69 * 33 * MS]
    assert flooded["coil_error"] == quiet["coil_error"]
    admission = flooded["admission"]
    assert admission["refused_total"] == n_forged > 0
    assert admission["refused_by_kind"] == {"second_publisher": n_forged}
    assert admission["contested"] == [] and "verdict" not in flooded
    assert admission["liveliness_changes"] == 2
    assert (
        flooded["keys"][key("sim/truth/state")]["count"]
        == 90 + admission["refused"][key("sim/truth/state")]["second_publisher"]
    )
    assert quiet["admission"]["refused_total"] == 0


def test_a_restarted_producer_is_taken_when_its_old_token_is_gone():
    messages, _ = run(60)
    restart = 30
    restarted = []
    for i, item in enumerate(messages):
        if item[0] == key("sim/truth/state") and (i - 2) // 2 >= restart:
            item = (*item[:3], source("8444"))  # the new sim session
        restarted.append(item)
        if item[0] == key("motion_compensator/goal") and (i - 2) // 2 == restart - 1:
            restarted += [token("sim", SIM, False, item[1]), token("sim", "8444", True, item[1])]
    report = build_report(restarted)
    assert report["admission"]["refused_total"] == 0
    assert report["admission"]["sessions"][key("sim/truth/state")] == 2
    assert report["keys"][key("sim/truth/state")]["seq_resets"] == 0  # seq grew on


def test_two_sessions_holding_the_producer_token_make_the_record_contested():
    messages, _ = run()
    # A second session that also holds the sim's token (a second sim, or its stolen password).
    messages = [token("sim", FORGER, True, T0 - 50 * MS)] + forged(messages, every=5)
    report = build_report(messages)
    truth_key = key("sim/truth/state")
    assert report["admission"]["contested"] == [truth_key]
    assert report["verdict"] == CONTESTED + truth_key
    assert report["coil_error"] is None and report["head_error"] is None
    checks = check_targets(report)
    assert [c.met for c in checks] == [False]
    assert checks[0].describe().startswith(f"record contested: {truth_key}")


def test_a_sample_the_recorder_took_late_is_judged_when_it_was_sent():
    """The recorder (below the loop's priority) logs an arm state 400 ms after it was sent:
    consumers took it at once, so the report does too; one sent 400 ms after its stamp
    (stale when sent) is refused."""
    from tmsbot.schemas import JointState

    def state(seq: int, stamp: int, sent: int) -> bytes:
        header = Header(stamp_ns=stamp, seq=seq, frame_id="joints", sent_ns=sent)
        return JointState(header=header, position_rad=(0.1, 0, 0, 0, 0, 0)).to_json()

    name = key("robot_driver/joint_state")
    on_time = (name, T0 + 401 * MS, state(0, T0, T0 + MS), source(MC))
    late = (name, T0 + 900 * MS, state(1, T0 + 100 * MS, T0 + 500 * MS), source(MC))
    admission = build_report([on_time, late])["admission"]
    assert admission["refused"] == {name: {"stale": 1}}


def test_the_pulse_section_counts_only_the_stimulators_own_pulses(tmp_path):
    """A recording (the recorder's writer) with the stimulator's 5 pulses and 3 forged ones
    from another session: ``tmsbot report`` counts 5 and refuses 3 as second publisher."""
    from tmsbot.schemas.stimulation import Pulse
    from tmsbot.services.recorder.cli import report_file
    from tmsbot.services.recorder.writer import McapRecordWriter

    def pulse(i: int) -> Pulse:
        due = T0 + i * 20 * MS
        return Pulse(
            header=Header(stamp_ns=due, seq=i, frame_id="head"), index=i, protocol="itbs",
            backend="sim", intensity_pct_mso=50, planned_index=i, train=0, due_ns=due,
            planned_ns=due, enabled=True, on_target=True, tracking_state="TRACKING",
        )  # fmt: skip

    stim, forger = source("9555"), source(FORGER)
    writer = McapRecordWriter(tmp_path / "run.mcap")
    token_msg = token("stimulator", "9555", True, T0 - 10 * MS)
    writer.write(token_msg[0], token_msg[2], token_msg[1])
    name = key("stimulator/pulse")
    for i in range(5):
        p = pulse(i)
        writer.write(name, p.to_json(), p.header.stamp_ns + MS, stim)
        if i < 3:
            forged_pulse = p.model_copy(update={"index": 100 + i, "intensity_pct_mso": 90})
            writer.write(name, forged_pulse.to_json(), p.header.stamp_ns + 2 * MS, forger)
    writer.close()
    report = report_file(tmp_path / "run.mcap")
    assert report["pulses"]["count"] == 5
    assert report["admission"]["refused"] == {name: {"second_publisher": 3}}
