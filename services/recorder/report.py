"""Turns recorded messages into figures: rates, gaps, per-stage latency, head and coil error.

Pure: takes an iterable of ``(key, log_time_ns, payload[, publisher])`` and returns a
JSON-serialisable dict (:func:`build_report`); no bus, no clock, no file. Only what a consumer
would have admitted counts (:mod:`~tmsbot.services.recorder.admission`: the bus's own admission
replayed over the recording); a record that cannot be attributed to one producer per key gets
the verdict "record contested: KEY" instead of figures. Every field is described in
``REPORT_FIELDS.md`` beside this module. :func:`collect` keeps the time series that
``plots.py`` draws.
"""

from __future__ import annotations

import collections
import contextlib
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tmsbot.schemas.keys import ROOT, spec_for_key
from tmsbot.services.recorder import force_report, pulse_report
from tmsbot.services.recorder.admission import LIVELINESS_TOPIC, RecordAdmission
from tmsbot.services.recorder.evaluate import fit_head_offset, head_offset, tracking_error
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
#: End-to-end latency targets (depth frame stamp -> joint command, tracked frames; see
#: docs/design.md#targets): every run of several fresh demo runs on a 2-core machine
#: (tests/bench/latency_runs.py).
TARGET_P50_MS = 15.0
TARGET_P99_MS = 25.0
TRUTH_NAME = "sim/truth/state"
TRACKER_NAME = "head_tracker/pose"
GOAL_NAME = "motion_compensator/goal"
CAMERA_HEALTH_NAME = "camera/health"
CALIBRATION_GOAL_NAME = "calibrator/goal"
#: Topics of the Foxglove channels the recorder adds (services/recorder/foxglove.py).
VIZ_PREFIX = "/viz/"
#: Goals of one mode further apart than this (s) start a new phase interval.
PHASE_GAP_S = 3.0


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


# --------------------------------------------------------------------------- statistics


def _r(x: float | None, digits: int = 3) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), digits)


def latency_stats(values_ms: np.ndarray) -> dict[str, Any]:
    """n, mean, min, p50, p95, p99 (numpy's linear interpolation) and max of latencies in ms."""
    values_ms = np.asarray(values_ms, dtype=float)
    if values_ms.size == 0:
        return {k: None for k in ("mean_ms", "min_ms", "p50_ms", "p95_ms", "p99_ms", "max_ms")} | {
            "n": 0
        }
    p50, p95, p99 = np.percentile(values_ms, [50, 95, 99])
    return {
        "n": int(values_ms.size),
        "mean_ms": _r(values_ms.mean()),
        "min_ms": _r(values_ms.min()),
        "p50_ms": _r(p50),
        "p95_ms": _r(p95),
        "p99_ms": _r(p99),
        "max_ms": _r(values_ms.max()),
    }


def error_stats(values: np.ndarray, unit: str) -> dict[str, Any]:
    """n, RMS, p95 and max of an error series; field names carry ``unit`` (``mm``, ``deg``)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return {"n": 0, f"rms_{unit}": None, f"p95_{unit}": None, f"max_{unit}": None}
    return {
        "n": int(values.size),
        f"rms_{unit}": _r(np.sqrt(np.mean(values**2)), 4),
        f"p95_{unit}": _r(np.percentile(values, 95), 4),
        f"max_{unit}": _r(values.max(), 4),
    }


def seq_gaps(seqs: list[int]) -> tuple[int, int]:
    """``(gaps, resets)``: sum of forward seq jumps minus one, and count of non-increasing steps."""
    if len(seqs) < 2:
        return 0, 0
    steps = np.diff(np.asarray(seqs, dtype=np.int64))
    return int(np.sum(steps[steps > 1] - 1)), int(np.sum(steps <= 0))


# --------------------------------------------------------------------------- analyses


def primary_rig(data: ReportData) -> str | None:
    """The rig with the most messages (the one head and coil figures are about)."""
    return data.rig_counts.most_common(1)[0][0] if data.rig_counts else None


def stage_latencies(
    data: ReportData, tracking_only: bool = False
) -> dict[str, dict[str, np.ndarray]]:
    """Latencies in ms: ``stage`` (hop from the previous stage) and ``since_frame`` per stage.

    A hop is ``sent_ns(stage) - sent_ns(previous)`` for the same (rig, source_stamp_ns), the
    first the camera's relay of the simulator's frame (:data:`RELAY_SOURCE`, when recorded);
    since-frame is ``sent_ns(stage) - source_stamp_ns``. Messages with ``sent_ns == 0`` are
    left out (they were not stamped by the bus runtime). ``tracking_only``: only the frames
    that drove a ``track`` goal (in a rig with goals): the loop that follows the head, not the
    approach, hold or calibration moves, whose goals come from a timer and only carry the
    newest frame's stamp.
    """
    hops: dict[str, np.ndarray] = {}
    since: dict[str, np.ndarray] = {}
    rigs = {rig for rig, _ in data.sent}
    relay: list[int] = []
    for rig in rigs:
        source = data.sent.get((rig, RELAY_SOURCE), {})
        relayed = data.sent.get((rig, CHAIN[0]), {})
        if tracking_only and rig in data.goals:
            keep = data.track_sources.get(rig, set())
            relayed = {src: sent for src, sent in relayed.items() if src in keep}
        relay += [sent - source[src] for src, sent in relayed.items() if source.get(src, 0) > 0]
    if relay:
        hops[f"{RELAY_SOURCE} -> {CHAIN[0]}"] = np.asarray(relay, dtype=float) / 1e6
    for i, stage in enumerate(CHAIN):
        hop_values: list[int] = []
        since_values: list[int] = []
        for rig in rigs:
            current = data.sent.get((rig, stage), {})
            if tracking_only and rig in data.goals:
                keep = data.track_sources.get(rig, set())
                current = {src: sent for src, sent in current.items() if src in keep}
            since_values += [sent - src for src, sent in current.items() if sent > 0]
            if i > 0:
                previous = data.sent.get((rig, CHAIN[i - 1]), {})
                hop_values += [
                    sent - previous[src]
                    for src, sent in current.items()
                    if sent > 0 and previous.get(src, 0) > 0
                ]
        since[stage] = np.asarray(since_values, dtype=float) / 1e6
        if i > 0:
            hops[f"{CHAIN[i - 1]} -> {stage}"] = np.asarray(hop_values, dtype=float) / 1e6
    return {"stage": hops, "since_frame": since}


def camera_relay_figures(data: ReportData) -> dict[str, Any]:
    """The camera's own relay time (receive -> publish, ms) from its heartbeats: the median of
    the heartbeats' p50s and the worst p99 (each heartbeat covers the last 300 frames)."""
    rig = primary_rig(data)
    windows = data.camera_relay.get(rig, []) if rig is not None else []
    if not windows:
        return {"n_heartbeats": 0, "p50_ms": None, "p99_ms_worst": None}
    p50s, p99s = zip(*windows, strict=True)
    return {
        "n_heartbeats": len(windows),
        "p50_ms": _r(float(np.median(p50s))),
        "p99_ms_worst": _r(max(p99s)),
    }


@dataclass
class HeadErrors:
    """Head-tracking error per TRACKING pose (n,): stamps (ns), mm, deg, two ways.

    ``position_mm``/``orientation_deg``: head-frame offset fixed at the first tracked frame of
    each head reference; ``position_fit_mm``/``orientation_fit_deg``: offset fitted over every
    frame of each reference (:func:`~tmsbot.services.recorder.evaluate.fit_head_offset`).
    """

    stamp_ns: np.ndarray
    position_mm: np.ndarray
    orientation_deg: np.ndarray
    match_dt_ms: np.ndarray
    position_fit_mm: np.ndarray
    orientation_fit_deg: np.ndarray
    reference_stamp_ns: np.ndarray
    #: (n, 3) m: the tracked head origin, and where the truth (with the first-frame offset)
    #: puts that same point; both in the camera frame.
    position_track_m: np.ndarray
    position_true_m: np.ndarray


def head_errors(data: ReportData, rig: str | None = None) -> HeadErrors:
    """Tracker ``T_cam_head`` against the truth at the nearest truth stamp.

    The tracker's head frame differs from the simulator's by a constant offset X per head
    reference (a rebuilt reference is a new head frame). Two figures, as
    :mod:`~tmsbot.services.recorder.evaluate` explains: X fixed at the first tracked frame
    of each reference (``X = inv(T_true0) @ T_track0``: what a coil taught then sees; an error
    in that frame is carried into every later one), and X fitted over all the reference's
    frames (removes every constant part: a lower bound). The error of frame t is
    ``inv(T_true_t @ X) @ T_track_t``, as its translation norm and rotation angle.
    """
    rig = primary_rig(data) if rig is None else rig
    empty = HeadErrors(*(np.zeros(0) for _ in range(7)), np.zeros((0, 3)), np.zeros((0, 3)))
    truth = data.truth.get(rig, [])
    tracked = [(s, T, r) for s, state, T, r in data.tracker.get(rig, []) if state == "TRACKING"]
    if not truth or not tracked:
        return empty
    truth = sorted(truth, key=lambda t: t[0])
    truth_stamps = np.asarray([t[0] for t in truth], dtype=np.int64)
    truth_T = np.stack([t[1] for t in truth])
    stamps = np.asarray([s for s, _, _ in tracked], dtype=np.int64)
    T_track = np.stack([T for _, T, _ in tracked])
    references = np.asarray([r for _, _, r in tracked], dtype=np.int64)
    idx = np.clip(np.searchsorted(truth_stamps, stamps), 1, len(truth_stamps) - 1)
    if len(truth_stamps) == 1:
        idx = np.zeros_like(stamps)
    else:
        left_closer = np.abs(stamps - truth_stamps[idx - 1]) <= np.abs(truth_stamps[idx] - stamps)
        idx = np.where(left_closer, idx - 1, idx)
    T_true = truth_T[idx]
    X = np.empty_like(T_track)
    X_fit = np.empty_like(T_track)
    for reference in np.unique(references):
        rows = np.flatnonzero(references == reference)
        X[rows] = head_offset(T_track[rows[0]], T_true[rows[0]])
        X_fit[rows] = fit_head_offset(T_track[rows], T_true[rows])
    position_mm, orientation_deg = tracking_error(T_track, T_true, X)
    position_fit_mm, orientation_fit_deg = tracking_error(T_track, T_true, X_fit)
    return HeadErrors(
        stamp_ns=stamps,
        position_mm=position_mm,
        orientation_deg=orientation_deg,
        match_dt_ms=np.abs(stamps - truth_stamps[idx]) / 1e6,
        position_fit_mm=position_fit_mm,
        orientation_fit_deg=orientation_fit_deg,
        reference_stamp_ns=references,
        position_track_m=T_track[:, :3, 3],
        position_true_m=(T_true @ X)[:, :3, 3],
    )


def frame_breakdown(
    data: ReportData, rig: str | None = None
) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Per tracked frame, the time spent in each stage up to the joint command.

    Returns ``(source_stamp_ns (n,), stage names (k,), ms (n, k))``: the first column is the
    frame's age when the camera sent it, then one hop per stage of :data:`CHAIN` up to
    :data:`END_TO_END_STAGE`; the row sums to the end-to-end latency. Only frames that drove a
    ``track`` goal and reached every stage.
    """
    rig = primary_rig(data) if rig is None else rig
    stages = list(CHAIN[: CHAIN.index(END_TO_END_STAGE) + 1])
    sent = [data.sent.get((rig, stage), {}) for stage in stages]
    keep = data.track_sources.get(rig)
    sources = sorted(
        src for src in sent[-1] if (keep is None or src in keep) and all(src in s for s in sent)
    )
    names = [f"{stages[0]} (since frame)"] + [s.split("/")[0] for s in stages[1:]]
    if not sources:
        return np.zeros(0, dtype=np.int64), names, np.zeros((0, len(stages)))
    times = np.asarray([[src] + [s[src] for s in sent] for src in sources], dtype=np.int64)
    return times[:, 0], names, np.diff(times, axis=1) / 1e6


def tracking_states_in_window(
    data: ReportData, window_ns: tuple[int, int] | None, rig: str | None = None
) -> dict[str, Any]:
    """Head poses by state inside the tracking phase (``window_ns``, the coil window).

    A LOST or INITIALISING pose there is a frame the loop had no head for: counted, never
    left out silently. Returns ``{poses, TRACKING, LOST, INITIALISING, not_tracking_fraction,
    lost_stamps_ns}``.
    """
    rig = primary_rig(data) if rig is None else rig
    counts = {"TRACKING": 0, "LOST": 0, "INITIALISING": 0}
    lost: list[int] = []
    if window_ns is not None:
        lo, hi = window_ns
        for stamp, state, _, _ in data.tracker.get(rig, []):
            if lo <= stamp <= hi:
                counts[state] = counts.get(state, 0) + 1
                if state != "TRACKING":
                    lost.append(stamp)
    total = sum(counts.values())
    return {
        "poses": total,
        **counts,
        "not_tracking_fraction": _r(len(lost) / total, 4) if total else None,
        "lost_stamps_ns": lost,
    }


def phases(data: ReportData, rig: str | None = None) -> list[tuple[str, int, int]]:
    """``[(name, start_ns, end_ns)]`` of the calibrate, approach and track phases, in time order.

    From goal stamps: ``calibrator/goal`` (calibrate) and ``motion_compensator/goal`` by mode;
    stamps of one phase more than :data:`PHASE_GAP_S` apart split it in two intervals.
    """
    rig = primary_rig(data) if rig is None else rig
    by_name: dict[str, list[int]] = {"calibrate": list(data.calibration_goals.get(rig, []))}
    for stamp, mode, _ in data.goals.get(rig, []):
        name = "calibrate" if mode == "calibrate" else mode
        by_name.setdefault(name, []).append(stamp)
    out: list[tuple[str, int, int]] = []
    for name, stamps in by_name.items():
        if not stamps:
            continue
        stamps = np.sort(np.asarray(stamps, dtype=np.int64))
        breaks = np.flatnonzero(np.diff(stamps) > PHASE_GAP_S * 1e9)
        starts = np.concatenate([[0], breaks + 1])
        ends = np.concatenate([breaks, [stamps.size - 1]])
        out += [(name, int(stamps[a]), int(stamps[b])) for a, b in zip(starts, ends, strict=True)]
    return sorted(out, key=lambda p: p[1])


@dataclass
class CoilErrors:
    """Simulator coil-to-target error during tracking: stamps (ns), mm, deg, clearance mm."""

    stamp_ns: np.ndarray
    error_mm: np.ndarray
    error_deg: np.ndarray
    clearance_mm: np.ndarray
    window_ns: tuple[int, int] | None


def coil_errors(data: ReportData, rig: str | None = None) -> CoilErrors:
    """Truth coil error for truth stamps between the first and last goal with mode ``track``."""
    rig = primary_rig(data) if rig is None else rig
    track_stamps = [s for s, mode, _ in data.goals.get(rig, []) if mode == "track"]
    if not track_stamps:
        return CoilErrors(*(np.zeros(0) for _ in range(4)), None)
    lo, hi = min(track_stamps), max(track_stamps)
    rows = [
        (s, e_mm, e_deg, np.nan if c is None else c)
        for s, _, _, e_mm, e_deg, c in sorted(data.truth.get(rig, []), key=lambda t: t[0])
        if lo <= s <= hi and e_mm is not None and e_deg is not None
    ]
    if not rows:
        return CoilErrors(*(np.zeros(0) for _ in range(4)), (lo, hi))
    arr = np.asarray(rows, dtype=float)
    return CoilErrors(arr[:, 0].astype(np.int64), arr[:, 1], arr[:, 2], arr[:, 3], (lo, hi))


# --------------------------------------------------------------------------- summary


def summarise(data: ReportData) -> dict[str, Any]:
    """The report dict of :func:`collect`'s data (fields: ``REPORT_FIELDS.md``)."""
    keys: dict[str, Any] = {}
    refused = data.admission.counters.snapshot()["refused"]
    for key_expr in sorted(data.keys):
        kd = data.keys[key_expr]
        kd.invalid = refused.get(key_expr, {}).get("invalid", 0)
        log_ns = np.asarray(kd.log_ns, dtype=np.int64)
        gaps, resets = seq_gaps(kd.seqs)
        entry: dict[str, Any] = {
            "name": kd.name,
            "registered": kd.registered,
            "count": len(kd.log_ns),
            "invalid": kd.invalid,
            "refused": sum(refused.get(key_expr, {}).values()),
            "rate_hz": None,
            "period_ms_mean": None,
            "jitter_ms": None,
            "gaps": gaps,
            "seq_resets": resets,
        }
        if log_ns.size >= 2:
            periods = np.diff(np.sort(log_ns)) / 1e6
            span_s = (log_ns.max() - log_ns.min()) / 1e9
            entry["rate_hz"] = _r((log_ns.size - 1) / span_s) if span_s > 0 else None
            entry["period_ms_mean"] = _r(periods.mean())
            entry["jitter_ms"] = _r(periods.std())
        keys[key_expr] = entry

    lat_all = stage_latencies(data)
    lat = stage_latencies(data, tracking_only=True)
    e2e = latency_stats(lat["since_frame"][END_TO_END_STAGE])
    e2e["target_p50_ms"] = TARGET_P50_MS
    e2e["target_p99_ms"] = TARGET_P99_MS
    e2e["meets_target"] = (
        None
        if e2e["n"] == 0
        else bool(e2e["p50_ms"] <= TARGET_P50_MS and e2e["p99_ms"] <= TARGET_P99_MS)
    )
    latency = {
        "stages": {name: latency_stats(v) for name, v in lat["stage"].items()},
        "since_frame": {name: latency_stats(v) for name, v in lat["since_frame"].items()},
        "end_to_end": e2e,
        "end_to_end_all_goals": latency_stats(lat_all["since_frame"][END_TO_END_STAGE]),
        "to_servo": latency_stats(lat["since_frame"][SERVO_STAGE]),
        "camera_relay_own": camera_relay_figures(data),
    }

    rig = primary_rig(data)
    head = head_errors(data, rig)
    coil = coil_errors(data, rig)
    states = collections.Counter(state for _, state, _, _ in data.tracker.get(rig, []))
    in_window = tracking_states_in_window(data, coil.window_ns, rig)
    t0 = data.first_log_ns or 0
    span = None if data.first_log_ns is None else _r((data.last_log_ns - data.first_log_ns) / 1e9)
    report = {
        "n_messages": data.n_messages,
        "n_viz_messages": data.n_viz_messages,
        "n_keys": len(data.keys),
        "duration_s": span,
        "rig": rig,
        "invalid_total": sum(kd.invalid for kd in data.keys.values()),
        "gaps_total": sum(v["gaps"] for v in keys.values()),
        "keys": keys,
        "latency": latency,
        "tracking_states": dict(sorted(states.items())),
        "phases": [
            {"name": name, "start_s": _r((a - t0) / 1e9), "end_s": _r((b - t0) / 1e9)}
            for name, a, b in phases(data, rig)
        ],
        "head_error": {
            "n": int(head.position_mm.size),
            "offset": "fixed at the first tracked frame of each head reference",
            "references": int(np.unique(head.reference_stamp_ns).size),
            "position": error_stats(head.position_mm, "mm"),
            "orientation": error_stats(head.orientation_deg, "deg"),
            "fitted_offset": {
                "offset": "fitted over every tracked frame of each head reference",
                "position": error_stats(head.position_fit_mm, "mm"),
                "orientation": error_stats(head.orientation_fit_deg, "deg"),
            },
            "match_dt_ms_max": _r(head.match_dt_ms.max()) if head.match_dt_ms.size else None,
            "tracking_phase": {k: v for k, v in in_window.items() if k != "lost_stamps_ns"},
        },
        "coil_error": {
            "n": int(coil.error_mm.size),
            "window_ns": list(coil.window_ns) if coil.window_ns else None,
            "position": error_stats(coil.error_mm, "mm"),
            "orientation": error_stats(coil.error_deg, "deg"),
            "clearance_min_mm": _r(np.nanmin(coil.clearance_mm))
            if coil.clearance_mm.size and np.isfinite(coil.clearance_mm).any()
            else None,
        },
        "force": force_report.force_section(data.force, rig, coil.window_ns),
        "safety": {
            "total": int(sum(data.safety_by_kind.values())),
            "by_kind": dict(sorted(data.safety_by_kind.items())),
            "by_key": dict(sorted(data.safety_by_key.items())),
        },
        "admission": data.admission.summary() | {"liveliness_changes": data.n_liveliness},
    }
    contested = data.admission.contested()
    if contested:
        # Figures of a record no one can attribute would be anybody's: none are given.
        report["verdict"] = CONTESTED + ", ".join(contested)
        for section in CONTESTED_SECTIONS:
            report[section] = None
    return report


#: The verdict of a record with a contested key (followed by the keys).
CONTESTED = "record contested: "
#: The figures a contested record does not give.
CONTESTED_SECTIONS = ("latency", "head_error", "coil_error", "force", "phases")


def build_report(messages: Iterable[tuple[str, int, bytes]]) -> dict[str, Any]:
    """Report of ``(key, log_time_ns, payload)`` messages; JSON-serialisable (``json.dumps``)."""
    return summarise(collect(messages))


def report_json(report: dict[str, Any]) -> str:
    """The report as indented JSON text."""
    return json.dumps(report, indent=2, sort_keys=False)


# --------------------------------------------------------------------------- targets


#: What a demo run must meet (docs/design.md#targets; head tracking: the demo's nominal-noise
#: row).
TARGETS = {
    "coil_rms_mm": 1.0,
    "coil_rms_deg": 0.5,
    "coil_max_mm": 3.0,
    "head_rms_mm": 0.5,
    "head_rms_deg": 0.25,
    "latency_p50_ms": TARGET_P50_MS,
    "latency_p99_ms": TARGET_P99_MS,
    #: The whole stack's memory as PSS (shared pages once), MB; judged when the report has a
    #: demo section (a demo measured it), never from a recording alone.
    "stack_pss_mb": 1500.0,
}
#: Safety kinds that fail a run whenever they happen (contact with the head, the arm's
#: controller refusing a command).
FAILING_SAFETY_KINDS = ("contact", "protective_stop")


@dataclass(frozen=True)
class TargetCheck:
    """One target of a run: the measured value (None when the recording has no figure for it),
    the limit, and whether it was met (a missing figure is not met)."""

    name: str
    value: float | None
    limit: float
    unit: str

    @property
    def met(self) -> bool:
        return self.value is not None and self.value <= self.limit

    def describe(self) -> str:
        if self.name.startswith(CONTESTED):
            return f"{self.name} (more than one publisher: no figures)"
        if self.value is None:
            return f"{self.name}: no figure (target <= {self.limit:g} {self.unit})"
        return f"{self.name} {self.value:.3g} {self.unit} > {self.limit:g} {self.unit}"


def check_targets(report: dict[str, Any]) -> list[TargetCheck]:
    """Every target of :data:`TARGETS` plus one zero-count check per failing safety kind."""

    def get(*path: str) -> float | None:
        node: Any = report
        for part in path:
            node = (node or {}).get(part) if isinstance(node, dict) else None
        return None if node is None else float(node)

    kinds = (report.get("safety") or {}).get("by_kind") or {}
    contested = (report.get("admission") or {}).get("contested") or []
    if contested:
        # No figure of a contested record is judged: the record itself fails.
        return [TargetCheck(CONTESTED + ", ".join(contested), float(len(contested)), 0.0, "keys")]
    checks = [
        TargetCheck(
            "coil error RMS", get("coil_error", "position", "rms_mm"), TARGETS["coil_rms_mm"], "mm"
        ),
        TargetCheck(
            "coil error RMS",
            get("coil_error", "orientation", "rms_deg"),
            TARGETS["coil_rms_deg"],
            "deg",
        ),
        TargetCheck(
            "coil error max", get("coil_error", "position", "max_mm"), TARGETS["coil_max_mm"], "mm"
        ),
        TargetCheck(
            "head tracking RMS",
            get("head_error", "position", "rms_mm"),
            TARGETS["head_rms_mm"],
            "mm",
        ),
        TargetCheck(
            "head tracking RMS",
            get("head_error", "orientation", "rms_deg"),
            TARGETS["head_rms_deg"],
            "deg",
        ),
        TargetCheck(
            "latency p50", get("latency", "end_to_end", "p50_ms"), TARGETS["latency_p50_ms"], "ms"
        ),
        TargetCheck(
            "latency p99", get("latency", "end_to_end", "p99_ms"), TARGETS["latency_p99_ms"], "ms"
        ),
    ] + [
        TargetCheck(kind.replace("_", " "), float(kinds.get(kind, 0)), 0.0, "events")
        for kind in FAILING_SAFETY_KINDS
    ]
    pss_mb = (report.get("demo") or {}).get("peak_stack_pss_mb")
    if pss_mb is not None:
        checks.append(TargetCheck("stack memory (PSS)", float(pss_mb) or None,
                                  TARGETS["stack_pss_mb"], "MB"))  # fmt: skip
    if report.get("force"):
        # In contact the coil sits below the taught (hover) target on purpose: its error
        # along the axis is the force loop's; the tangential error replaces the coil checks.
        checks = [c for c in checks if not c.name.startswith("coil error")]
    return (
        checks
        + force_report.force_checks(report, TargetCheck)
        + pulse_report.pulse_checks(report, TargetCheck)
    )


def summary_rows(report: dict[str, Any]) -> list[tuple[str, str, str]]:
    """``(what, measured, target)`` rows of the short table a person reads first."""
    coil = report.get("coil_error") or {}
    head = report.get("head_error") or {}
    e2e = (report.get("latency") or {}).get("end_to_end") or {}
    safety = report.get("safety") or {}

    def num(value: Any, fmt: str) -> str:
        return "n/a" if value is None else format(value, fmt)

    def pair(section: dict, a: str, b: str) -> str:
        mm = (section.get("position") or {}).get(a + "_mm")
        deg = (section.get("orientation") or {}).get(b + "_deg")
        return f"{num(mm, '.2f')} mm / {num(deg, '.2f')} deg"

    if report.get("verdict"):
        return [("verdict", report["verdict"], "no figures: a key had more than one publisher")]
    fitted = head.get("fitted_offset") or {}
    phase = head.get("tracking_phase") or {}
    kinds = safety.get("by_kind") or {}
    states = report.get("tracking_states") or {}
    return [
        ("coil error RMS", pair(coil, "rms", "rms"), "<= 1 mm / 0.5 deg"),
        ("coil error max", pair(coil, "max", "max"), "<= 3 mm"),
        (
            "head tracking RMS (offset at 1st frame)",
            pair(head, "rms", "rms"),
            "<= 0.5 mm / 0.25 deg",
        ),
        ("head tracking RMS (offset fitted)", pair(fitted, "rms", "rms"), "(lower bound)"),
        (
            "head poses not TRACKING while tracking",
            f"{phase.get('LOST', 0)} lost, {phase.get('INITIALISING', 0)} initialising "
            f"of {phase.get('poses', 0)}",
            "",
        ),
        (
            "latency frame -> joint command",
            f"p50 {num(e2e.get('p50_ms'), '.1f')} ms, p99 {num(e2e.get('p99_ms'), '.1f')} ms",
            f"p50 <= {TARGET_P50_MS:g}, p99 <= {TARGET_P99_MS:g} ms",
        ),
        (
            "contact / protective stops",
            f"{kinds.get('contact', 0)} / {kinds.get('protective_stop', 0)}",
            "0 / 0",
        ),
        ("safety events", ", ".join(f"{k} {v}" for k, v in kinds.items()) or "none", ""),
        ("tracking states", ", ".join(f"{k} {v}" for k, v in states.items()), ""),
        *force_report.force_rows(report),
        *pulse_report.pulse_rows(report),
        *(
            [
                (
                    "stack memory (PSS)",
                    f"{demo['peak_stack_pss_mb']:.0f} MB",
                    f"<= {TARGETS['stack_pss_mb']:.0f} MB",
                )
            ]  # fmt: skip
            if (demo := report.get("demo") or {}).get("peak_stack_pss_mb") is not None
            else []
        ),
    ]
