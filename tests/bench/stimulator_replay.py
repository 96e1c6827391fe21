"""Replays a recording through the stimulator's gate and schedule, offline: what a protocol
would have delivered on that run, scored against the simulator's truth. Prints one JSON object.

Inputs are taken from the recording as the stimulator reads them on the bus (head poses, the
arm's coil poses, the calibration, the taught target, safety latches, the e-stop), each
usable from its receive time (the recorder's log time) on. A virtual clock steps 1 ms; the
protocol starts ``--start-after-s`` after the first target. Each fired pulse is scored with
the simulator's coil error (``sim/truth/state``) at its time: the stimulator never sees it.

    python tests/bench/stimulator_replay.py RUN.mcap [--protocol itbs] [--hold-policy hold]
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np
from pydantic import ValidationError

from tmsbot.schemas import CalibrationResult, EStop, HeadPose, SafetyEvent, Target
from tmsbot.schemas.geometry import Transform, invert
from tmsbot.schemas.tracking import SimTruth
from tmsbot.services.recorder.reader import RecordingReader
from tmsbot.services.stimulator import protocols
from tmsbot.services.stimulator.gate import Gate, GateInputs
from tmsbot.services.stimulator.record import interpolate_pose, navigator_error
from tmsbot.services.stimulator.schedule import Schedule

MODELS = {
    "head_tracker/pose": HeadPose, "robot_driver/coil_pose": Transform,
    "calibrator/result": CalibrationResult, "motion_compensator/target": Target,
    "motion_compensator/safety": SafetyEvent, "robot_driver/safety": SafetyEvent,
    "operator/estop": EStop, "sim/truth/state": SimTruth,
}  # fmt: skip


def load(path):
    """(log_ns, name, message) of the keys the stimulator reads, in log-time order."""
    out, invalid = [], Counter()
    for m in RecordingReader(path).messages():
        name = m.key.split("/", 2)[-1]
        model = MODELS.get(name)
        if model is None:
            continue
        try:
            out.append((m.log_time_ns, name, model.from_json(m.payload)))
        except ValidationError:
            invalid[name] += 1
    out.sort(key=lambda x: x[0])
    return out, invalid


def rms_max(v: np.ndarray) -> dict:
    if v.size == 0:
        return {"rms": None, "max": None}
    return {"rms": round(float(np.sqrt(np.mean(v**2))), 3), "max": round(float(v.max()), 3)}


def main(args) -> dict:
    events, invalid = load(args.recording)
    coil = [(e[0], e[2].header.stamp_ns, e[2].pose.to_matrix()) for e in events
            if e[1] == "robot_driver/coil_pose"]  # fmt: skip
    head = [(e[0], e[2]) for e in events if e[1] == "head_tracker/pose"]
    truth = [e[2] for e in events if e[1] == "sim/truth/state" and e[2].coil_error_mm is not None]
    targets = [e for e in events if e[1] == "motion_compensator/target"]
    if not targets or not coil or not head:
        return {"error": "the recording has no target, coil or head poses", "invalid": invalid}
    coil_log = np.array([c[0] for c in coil])
    coil_stamp = np.array([c[1] for c in coil])
    coil_T = np.stack([c[2] for c in coil])
    head_log = np.array([h[0] for h in head])
    truth_stamp = np.array([t.header.stamp_ns for t in truth])
    others = [e for e in events if e[1] not in ("robot_driver/coil_pose", "head_tracker/pose",
                                                "sim/truth/state")]  # fmt: skip
    protocol = protocols.named(args.protocol, args.intensity)
    sched = Schedule(protocol, args.hold_policy)
    gate = Gate()
    t0 = targets[0][0] + round(args.start_after_s * 1e9)
    t_end = min(coil_log[-1], head_log[-1])
    sched.start(t0)
    state = {"T_base_cam": None, "target": None, "holds": {}, "estop": False}
    k_other, open_ms, total_ms = 0, 0, 0
    fired, reasons_closed = [], Counter()
    t = t0
    while t <= t_end and sched.state == "running":
        while k_other < len(others) and others[k_other][0] <= t:
            _, name, msg = others[k_other]
            k_other += 1
            if name == "calibrator/result":
                state["T_base_cam"] = msg.T_base_cam.to_matrix()
            elif name == "motion_compensator/target":
                state["target"] = msg.T_head_coil.to_matrix()
            elif name == "operator/estop":
                state["estop"] = msg.engaged
            elif msg.action in ("hold", "retract", "stop"):
                state["holds"][msg.source] = msg.kind
            elif msg.kind == "resume":
                state["holds"].pop(msg.source, None)
        i_head = int(np.searchsorted(head_log, t, side="right")) - 1
        n_coil = int(np.searchsorted(coil_log, t, side="right"))
        hp = head[i_head][1] if i_head >= 0 else None
        err = (None, None)
        ages = (0.0, 0.0)
        if hp is not None and hp.state == "TRACKING" and n_coil and state["T_base_cam"] is not None:
            lo = max(0, n_coil - 64)
            T_base_coil, _ = interpolate_pose(coil_stamp[lo:n_coil], coil_T[lo:n_coil],
                                              hp.header.stamp_ns)  # fmt: skip
            T_head_coil = invert(state["T_base_cam"] @ hp.T_cam_head.to_matrix()) @ T_base_coil
            e = navigator_error(T_head_coil, state["target"])
            err = (e.distance_mm, e.rotation_deg)
            ages = ((t - coil_stamp[n_coil - 1]) / 1e6, (t - hp.header.stamp_ns) / 1e6)
        verdict = gate.update(GateInputs(
            error_mm=err[0], error_deg=err[1], tracking_state=hp.state if hp else "NONE",
            coil_age_ms=ages[0], head_age_ms=ages[1], holds=tuple(state["holds"]),
            estop=state["estop"], missing="inputs",
        ))  # fmt: skip
        total_ms += 1
        open_ms += verdict.open
        if not verdict.open:
            reasons_closed[verdict.kind] += 1
        due = sched.step(t, verdict.open, verdict.kind)
        if due is not None:
            sched.fired_one()
            j = int(np.clip(np.searchsorted(truth_stamp, t), 0, len(truth) - 1))
            fired.append((t, err[0], err[1], truth[j].coil_error_mm, truth[j].coil_error_deg))
        t += 1_000_000
    f = np.array(fired) if fired else np.zeros((0, 5))
    truth_ok = (f[:, 3] <= 1.5) & (f[:, 4] <= 3.0)
    return {
        "recording": str(args.recording),
        "protocol": protocol.name,
        "hold_policy": args.hold_policy,
        "planned": protocol.n_pulses,
        "fired": len(fired),
        "finished": sched.state == "done",
        "replayed_s": round(total_ms / 1e3, 1),
        "gate_open_fraction": round(open_ms / max(total_ms, 1), 4),
        "gate_closed_ms_by_reason": dict(reasons_closed),
        "held_back": dict(sched.held_back),
        "skipped": dict(sched.skipped),
        "seen_error_mm": rms_max(f[:, 1]),
        "seen_error_deg": rms_max(f[:, 2]),
        "truth_error_mm": rms_max(f[:, 3]),
        "truth_error_deg": rms_max(f[:, 4]),
        "truth_on_target_fraction": round(float(truth_ok.mean()), 4) if fired else None,
        "invalid_messages": dict(invalid),
    }  # fmt: skip


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("recording")
    parser.add_argument("--protocol", default="itbs")
    parser.add_argument("--intensity", type=float, default=50.0)
    parser.add_argument("--hold-policy", default="hold", choices=("hold", "skip"))
    parser.add_argument("--start-after-s", type=float, default=2.0)
    print(json.dumps(main(parser.parse_args())))
