"""Gathers what the report needs from a recording in one pass, admitting every message as a
consumer would.

Only what a consumer would have admitted counts (:mod:`~tmsbot.services.recorder.admission`:
the bus's own admission replayed over the recording); every message counts in its key's count
and rate. :func:`collect` keeps the time series the report's figures
(:mod:`~tmsbot.services.recorder.analyses`) and ``plots.py`` are computed from.
"""

from __future__ import annotations

import collections
import contextlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from tmsbot.schemas.keys import ROOT, spec_for_key
from tmsbot.services.recorder import force_report
from tmsbot.services.recorder.admission import LIVELINESS_TOPIC, RecordAdmission
from tmsbot.services.recorder.writer import header_fields

#: The processing chain of one depth frame, in order.
CHAIN = (
    "camera/depth",
    "head_tracker/pose",
    "motion_compensator/goal",
    "ik_solver/joint_command",
    "robot_driver/servo",
)
#: The simulated camera's frames, relayed by the camera service to ``camera/depth`` (the
#: relay hop is ``sent_ns(camera/depth) - sent_ns(sim/depth)`` for the same frame stamp).
RELAY_SOURCE = "sim/depth"
END_TO_END_STAGE = "ik_solver/joint_command"
SERVO_STAGE = "robot_driver/servo"
TRUTH_NAME = "sim/truth/state"
TRACKER_NAME = "head_tracker/pose"
GOAL_NAME = "motion_compensator/goal"
CAMERA_HEALTH_NAME = "camera/health"
CALIBRATION_GOAL_NAME = "calibrator/goal"
#: Topics of the Foxglove channels the recorder adds (services/recorder/foxglove.py).
VIZ_PREFIX = "/viz/"


@dataclass
class KeyData:
    """Per-key raw figures gathered while reading."""

    name: str | None
    rig: str | None
    registered: bool
    log_ns: list[int] = field(default_factory=list)
    seqs: list[int] = field(default_factory=list)
    invalid: int = 0


@dataclass
class ReportData:
    """Everything the summary and the plots need, gathered in one pass over the messages.

    Times are ns (wall clock); poses are (4, 4) float64 arrays.
    """

    keys: dict[str, KeyData] = field(default_factory=dict)
    #: (rig, stage name) -> {source_stamp_ns: first sent_ns}
    sent: dict[tuple[str, str], dict[int, int]] = field(default_factory=dict)
    #: rig -> count of messages (picks the rig the head/coil analysis is about)
    rig_counts: collections.Counter = field(default_factory=collections.Counter)
    #: rig -> [(stamp_ns, state, T_cam_head or None)]
    #: (stamp_ns, state, T_cam_head or None, reference_stamp_ns) per head pose.
    tracker: dict[str, list[tuple[int, str, np.ndarray | None, int]]] = field(default_factory=dict)
    #: rig -> [(stamp_ns, T_cam_head, T_base_coil, coil_error_mm, coil_error_deg, clearance_mm)]
    truth: dict[str, list[tuple]] = field(default_factory=dict)
    #: rig -> [(stamp_ns, mode, T_base_coil)]
    goals: dict[str, list[tuple[int, str, np.ndarray]]] = field(default_factory=dict)
    #: rig -> source stamps of the frames that drove a goal of mode ``track``
    track_sources: dict[str, set[int]] = field(default_factory=dict)
    #: rig -> stamps (ns) of the calibrator's flange goals (the calibration phase)
    calibration_goals: dict[str, list[int]] = field(default_factory=dict)
    safety_by_kind: collections.Counter = field(default_factory=collections.Counter)
    safety_by_key: collections.Counter = field(default_factory=collections.Counter)
    n_messages: int = 0
    #: Foxglove ``/viz/*`` messages (pictures of the others, not counted in ``n_messages``)
    n_viz_messages: int = 0
    first_log_ns: int | None = None
    last_log_ns: int | None = None
    #: rig -> contact-mode figures (services/recorder/force_report.py)
    force: dict = field(default_factory=dict)
    #: rig -> [(relay_p50_ms, relay_p99_ms)] from the camera's heartbeats: its own receive ->
    #: publish time over the last frames (received sources only)
    camera_relay: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    #: The bus's admission replayed over the recording (what a consumer would have taken).
    admission: RecordAdmission = field(default_factory=RecordAdmission)
    #: Liveliness token changes recorded (not bus messages: not in ``n_messages``).
    n_liveliness: int = 0


def _split(key_expr: str) -> tuple[str | None, str | None]:
    parts = key_expr.split("/", 2)
    if len(parts) == 3 and parts[0] == ROOT:
        return parts[1], parts[2]
    return None, None


def collect(
    messages: Iterable[tuple], on_admitted: Callable[[str, int, bytes], object] | None = None
) -> ReportData:
    """Admit every message once, as a consumer would, keeping what the report needs of those
    taken (every message counts in its key's count and rate; only admitted ones in figures).

    Parameters
    ----------
    messages
        ``(key, log_time_ns, payload)`` or ``(key, log_time_ns, payload, publisher)`` in
        receive order (as the recorder wrote them; ``publisher`` as its channel names it,
        ``RecordedMessage.publisher``: without one, every message counts as one anonymous
        publisher's). Liveliness changes (:data:`LIVELINESS_TOPIC`) in their place.
    on_admitted
        Called ``(key, log_time_ns, payload)`` for every registered message admitted (the
        pulse section's collector: it sees only what a consumer would have taken).
    """
    data = ReportData()
    for item in messages:
        key_expr, log_ns, payload = item[:3]
        publisher = item[3] if len(item) > 3 else ""
        if key_expr == LIVELINESS_TOPIC:
            data.n_liveliness += 1
            data.admission.token(payload)
            continue
        if key_expr.startswith(VIZ_PREFIX):
            data.n_viz_messages += 1
            continue
        data.n_messages += 1
        data.first_log_ns = log_ns if data.first_log_ns is None else min(data.first_log_ns, log_ns)
        data.last_log_ns = log_ns if data.last_log_ns is None else max(data.last_log_ns, log_ns)
        kd = data.keys.get(key_expr)
        spec = spec_for_key(key_expr)
        if kd is None:
            rig, name = _split(key_expr)
            kd = data.keys[key_expr] = KeyData(name=name, rig=rig, registered=spec is not None)
        kd.log_ns.append(log_ns)
        if kd.rig is not None:
            data.rig_counts[kd.rig] += 1
        if spec is None:
            _, seq = header_fields(payload)
            if seq is not None:
                kd.seqs.append(seq)
            continue
        message = data.admission.admit(key_expr, spec, payload, publisher, log_ns)
        if message is None:
            continue
        if on_admitted is not None:
            on_admitted(key_expr, log_ns, payload)
        header = getattr(message, "header", None)
        if header is None:
            continue
        kd.seqs.append(header.seq)
        name, rig = spec.name, kd.rig
        if name == RELAY_SOURCE and header.sent_ns > 0:
            data.sent.setdefault((rig, name), {}).setdefault(header.stamp_ns, header.sent_ns)
        if header.source_stamp_ns > 0 and name in CHAIN:
            first = data.sent.setdefault((rig, name), {})
            stamp = header.source_stamp_ns
            if stamp not in first or header.sent_ns < first[stamp]:
                first[stamp] = header.sent_ns
        if name == TRACKER_NAME:
            T = message.T_cam_head.to_matrix() if message.T_cam_head is not None else None
            data.tracker.setdefault(rig, []).append(
                (header.stamp_ns, message.state, T, message.reference_stamp_ns)
            )
        elif name == TRUTH_NAME:
            data.truth.setdefault(rig, []).append(
                (
                    header.stamp_ns,
                    message.T_cam_head.to_matrix(),
                    message.T_base_coil.to_matrix(),
                    message.coil_error_mm,
                    message.coil_error_deg,
                    message.coil_clearance_mm,
                )
            )
        elif name == GOAL_NAME:
            data.goals.setdefault(rig, []).append(
                (header.stamp_ns, message.mode, message.T_base_coil.to_matrix())
            )
            if message.mode == "track" and header.source_stamp_ns > 0:
                data.track_sources.setdefault(rig, set()).add(header.source_stamp_ns)
        elif name == CALIBRATION_GOAL_NAME:
            data.calibration_goals.setdefault(rig, []).append(header.stamp_ns)
        elif name == CAMERA_HEALTH_NAME and "relay_p50_ms" in message.detail:
            with contextlib.suppress(KeyError, ValueError):
                data.camera_relay.setdefault(rig, []).append(
                    (float(message.detail["relay_p50_ms"]), float(message.detail["relay_p99_ms"]))
                )
        force_report.collect_message(data.force, name, rig, message)
        if name.endswith("/safety"):
            data.safety_by_kind[message.kind] += 1
            data.safety_by_key[name] += 1
    return data
