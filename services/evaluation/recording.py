"""What the evaluation takes from a recording: both robots' joint logs, the tracking window and
the head tracker's poses; never the simulator's truth (a real rig has none)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tmsbot.schemas.keys import spec_for_key

PHANTOM_KEY = "phantom/joint_state"
COIL_KEY = "robot_driver/joint_state"
GOAL_KEY = "motion_compensator/goal"
TRACKER_KEY = "head_tracker/pose"
#: Keys read; the simulator's truth keys are not among them.
KEYS = (PHANTOM_KEY, COIL_KEY, GOAL_KEY, TRACKER_KEY)


@dataclass
class RecordedLogs:
    """Arrays from one recording (stamps ns, joints rad, poses (n, 4, 4))."""

    phantom_stamp_ns: list[int] = field(default_factory=list)
    phantom_log_ns: list[int] = field(default_factory=list)
    phantom_q: list[tuple] = field(default_factory=list)
    phantom_models: set[str] = field(default_factory=set)
    phantom_seq: list[int] = field(default_factory=list)
    coil_stamp_ns: list[int] = field(default_factory=list)
    coil_q: list[tuple] = field(default_factory=list)
    coil_models: set[str] = field(default_factory=set)
    track_goal_ns: list[int] = field(default_factory=list)
    tracker_stamp_ns: list[int] = field(default_factory=list)
    tracker_T: list[np.ndarray] = field(default_factory=list)
    tracker_reference_ns: list[int] = field(default_factory=list)
    invalid: int = 0

    @property
    def window_ns(self) -> tuple[int, int] | None:
        """First and last goal of mode ``track`` (the report's coil window)."""
        if not self.track_goal_ns:
            return None
        return min(self.track_goal_ns), max(self.track_goal_ns)


def _sorted_unique(stamps: list[int], *columns: list) -> tuple:
    t = np.asarray(stamps, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate([[True], np.diff(t) > 0]) if t.size else np.zeros(0, bool)
    return (t[keep], *(np.asarray(c)[order][keep] for c in columns))


def collect(messages) -> RecordedLogs:
    """From ``(key, log_time_ns, payload)`` messages."""
    logs = RecordedLogs()
    for key_expr, log_ns, payload in messages:
        spec = spec_for_key(key_expr)
        if spec is None or spec.name not in KEYS:
            continue
        try:
            m = spec.model.from_json(payload)
        except ValueError:
            logs.invalid += 1
            continue
        h = m.header
        if spec.name == PHANTOM_KEY:
            logs.phantom_stamp_ns.append(h.stamp_ns)
            logs.phantom_log_ns.append(log_ns)
            logs.phantom_q.append(m.position_rad)
            logs.phantom_models.add(m.model)
            logs.phantom_seq.append(h.seq)
        elif spec.name == COIL_KEY:
            logs.coil_stamp_ns.append(h.stamp_ns)
            logs.coil_q.append(m.position_rad)
            logs.coil_models.add(m.model)
        elif spec.name == GOAL_KEY:
            if m.mode == "track":
                logs.track_goal_ns.append(h.stamp_ns)
        elif spec.name == TRACKER_KEY and m.state == "TRACKING" and m.T_cam_head is not None:
            logs.tracker_stamp_ns.append(h.stamp_ns)
            logs.tracker_T.append(m.T_cam_head.to_matrix())
            logs.tracker_reference_ns.append(m.reference_stamp_ns)
    return logs


def read_recording(path: str | Path) -> RecordedLogs:
    """Every readable message of an MCAP recording (a file cut by a kill included)."""
    from tmsbot.services.recorder.reader import RecordingReader

    reader = RecordingReader(path)
    return collect((m.key, m.log_time_ns, m.payload) for m in reader.messages())


def arrays(logs: RecordedLogs) -> dict[str, np.ndarray]:
    """The logs as sorted arrays (duplicate stamps dropped): ``phantom_t``, ``phantom_q``,
    ``phantom_log``, ``coil_t``, ``coil_q``, ``tracker_t``, ``tracker_T``, ``tracker_ref``."""
    pt, pq, plog = _sorted_unique(logs.phantom_stamp_ns, logs.phantom_q, logs.phantom_log_ns)
    ct, cq = _sorted_unique(logs.coil_stamp_ns, logs.coil_q)
    tt, tT, tr = _sorted_unique(
        logs.tracker_stamp_ns, logs.tracker_T or np.zeros((0, 4, 4)), logs.tracker_reference_ns
    )
    return {
        "phantom_t": pt,
        "phantom_q": pq.astype(np.float64).reshape(-1, 6),
        "phantom_log": plog.astype(np.int64),
        "coil_t": ct,
        "coil_q": cq.astype(np.float64).reshape(-1, 6),
        "tracker_t": tt,
        "tracker_T": tT.reshape(-1, 4, 4),
        "tracker_ref": tr.astype(np.int64),
    }
