"""The report's figures from collected data: latency and error statistics, per-stage
latencies, the camera's relay time, head and coil error, tracking states and phases."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tmsbot.services.recorder.evaluate import fit_head_offset, head_offset, tracking_error
from tmsbot.services.recorder.report_data import CHAIN, END_TO_END_STAGE, RELAY_SOURCE, ReportData

#: Goals of one mode further apart than this (s) start a new phase interval.
PHASE_GAP_S = 3.0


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
