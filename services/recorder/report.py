"""Turns recorded messages into figures: rates, gaps, per-stage latency, head and coil error.

Pure: takes an iterable of ``(key, log_time_ns, payload[, publisher])`` and returns a
JSON-serialisable dict (:func:`build_report`); no bus, no clock, no file. Only what a consumer
would have admitted counts (:mod:`~tmsbot.services.recorder.admission`: the bus's own admission
replayed over the recording); a record that cannot be attributed to one producer per key gets
the verdict "record contested: KEY" instead of figures. Every field is described in
``REPORT_FIELDS.md`` beside this module. The one pass over the messages is
:func:`~tmsbot.services.recorder.report_data.collect`, the figures
:mod:`~tmsbot.services.recorder.analyses`, the demo's targets and their checks
:mod:`~tmsbot.services.recorder.targets`.
"""

from __future__ import annotations

import collections
import json
from collections.abc import Iterable
from typing import Any

import numpy as np

from tmsbot.services.recorder import force_report
from tmsbot.services.recorder.analyses import (
    _r,
    camera_relay_figures,
    coil_errors,
    error_stats,
    head_errors,
    latency_stats,
    phases,
    primary_rig,
    seq_gaps,
    stage_latencies,
    tracking_states_in_window,
)
from tmsbot.services.recorder.report_data import (
    END_TO_END_STAGE,
    SERVO_STAGE,
    ReportData,
    collect,
)
from tmsbot.services.recorder.targets import CONTESTED, TARGET_P50_MS, TARGET_P99_MS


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


#: The figures a contested record does not give.
CONTESTED_SECTIONS = ("latency", "head_error", "coil_error", "force", "phases")


def build_report(messages: Iterable[tuple[str, int, bytes]]) -> dict[str, Any]:
    """Report of ``(key, log_time_ns, payload)`` messages; JSON-serialisable (``json.dumps``)."""
    return summarise(collect(messages))


def report_json(report: dict[str, Any]) -> str:
    """The report as indented JSON text."""
    return json.dumps(report, indent=2, sort_keys=False)
