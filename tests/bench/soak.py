"""Soak: the default demo stack for a long session with the head moving, minute by minute.

    python tests/bench/soak.py [--minutes 30] [--profile random_smooth] [--out out/bench_soak]
                               [--calibration FILE]

Runs ``tmsbot demo`` (every service its own process) for ``--minutes`` of tracking, then reads
the recording once and the supervisor's memory samples (``memory.json``) and prints one JSON
object: a row per minute of the tracking phase (coil error RMS / max against the simulator's
truth, latency frame -> joint command p50 / p99 of the commands answering tracked goals, PSS
per process and in all, recorder rate and bytes, safety events by kind) and the checks of a
session that does not drift: coil RMS in the last minute within 10 % of minute 5, PSS growth
between minute 5 and the last below 5 %, latency p99 never above the target in any minute,
the recorder losing nothing (its own dropped count, and no seq gap in any publisher's stream).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import json
from pathlib import Path

import numpy as np

from tmsbot.services.demo.run import TARGETS, DemoOptions, run_demo
from tmsbot.services.recorder.reader import RecordingReader

MINUTE_NS = 60_000_000_000


def _stats(values: list[float]) -> dict:
    if not values:
        return {"n": 0}
    a = np.asarray(values, dtype=float)
    return {
        "n": int(a.size),
        "rms": round(float(np.sqrt(np.mean(a * a))), 4),
        "max": round(float(a.max()), 4),
        "p50": round(float(np.percentile(a, 50)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
    }


def minute_rows(recording: Path) -> tuple[list[dict], dict]:
    """Per-minute figures of the tracking phase (from the first ``track`` goal), and totals."""
    track_start = None
    truth: list[tuple[int, float, float]] = []
    latency: list[tuple[int, float]] = []
    safety: list[tuple[int, str]] = []
    recorder_beats: list[tuple[int, dict]] = []
    counts: collections.Counter[int] = collections.Counter()
    sizes: collections.Counter[int] = collections.Counter()
    seqs: dict[tuple[str, str], list[tuple[int, int]]] = collections.defaultdict(list)
    reader = RecordingReader(recording)
    for m in reader.messages():
        try:
            d = json.loads(m.payload)
        except ValueError:
            continue
        if not isinstance(d, dict):
            continue
        header = d.get("header") or {}
        key = m.key.split("/", 2)[-1]
        counts[m.log_time_ns // MINUTE_NS] += 1
        sizes[m.log_time_ns // MINUTE_NS] += len(m.payload)
        if m.publisher not in ("", "anonymous") and "seq" in header and "/health" not in m.key:
            seqs[(m.key, m.publisher)].append((m.log_time_ns, int(header["seq"])))
        if key == "motion_compensator/goal" and d.get("mode") == "track" and track_start is None:
            track_start = m.log_time_ns
        elif key == "sim/truth/state" and d.get("coil_error_mm") is not None:
            truth.append((m.log_time_ns, d["coil_error_mm"], d.get("coil_error_deg") or 0.0))
        elif key == "ik_solver/joint_command" and d.get("status") == "ok":
            if d.get("goal_source") == "motion_compensator" and header.get("source_stamp_ns"):
                latency.append(
                    (m.log_time_ns, (header["sent_ns"] - header["source_stamp_ns"]) / 1e6)
                )
        elif key.endswith("/safety"):
            safety.append((m.log_time_ns, f"{d.get('kind')}/{d.get('action')}"))
        elif key == "recorder/health":
            recorder_beats.append((m.log_time_ns, d.get("detail") or {}))
    if track_start is None:
        return [], {"error": "no tracking phase in the recording"}
    gaps = 0
    for series in seqs.values():
        series.sort()
        s = [q for _, q in series]
        gaps += sum(b - a - 1 for a, b in zip(s, s[1:], strict=False) if b > a + 1)
    end = max(t for t, *_ in truth) if truth else track_start
    rows = []
    for minute in range(int((end - track_start) // MINUTE_NS) + 1):
        lo, hi = track_start + minute * MINUTE_NS, track_start + (minute + 1) * MINUTE_NS
        if hi > end + 1:
            break  # a partial last minute is no minute
        mm = [e for t, e, _ in truth if lo <= t < hi]
        deg = [e for t, _, e in truth if lo <= t < hi]
        lat = [v for t, v in latency if lo <= t < hi]
        beats = [b for t, b in recorder_beats if lo <= t < hi]
        wall_minute = lo // MINUTE_NS
        rows.append(
            {
                "minute": minute + 1,
                "coil_mm": _stats(mm),
                "coil_deg": _stats(deg),
                "latency_ms": _stats(lat),
                "safety": dict(collections.Counter(k for t, k in safety if lo <= t < hi)),
                "recorded_msgs_per_s": round(counts[wall_minute] / 60.0, 1),
                "recorded_mb": round(sizes[wall_minute] / 1e6, 2),
                "recorder_dropped": beats[-1].get("dropped") if beats else None,
            }
        )
    totals = {
        "track_start_ns": track_start,
        "seq_gaps": gaps,
        "recording_truncated": reader.truncated,
        "recording_mb": round(recording.stat().st_size / 1e6, 1),
    }
    return rows, totals


def add_memory(rows: list[dict], memory: Path, demo_start_ns: int, track_start_ns: int) -> None:
    """Put each minute's last PSS sample (MB per process and in all) into its row."""
    samples = json.loads(memory.read_text())["samples"]
    for row in rows:
        hi_s = (track_start_ns - demo_start_ns) / 1e9 + row["minute"] * 60.0
        before = [s for s in samples if s["t_s"] <= hi_s]
        if before:
            per = before[-1]["pss_bytes"]
            row["pss_mb"] = {k: round(v / 1e6, 1) for k, v in per.items()}
            row["pss_total_mb"] = round(sum(per.values()) / 1e6, 1)


def checks(rows: list[dict], totals: dict) -> dict:
    """The soak's pass/fail figures (minute 5 against the last)."""
    if len(rows) < 6:
        return {"error": f"only {len(rows)} full minutes: need at least 6"}
    m5, last = rows[4], rows[-1]
    rms5, rms_last = m5["coil_mm"].get("rms"), last["coil_mm"].get("rms")
    pss5, pss_last = m5.get("pss_total_mb"), last.get("pss_total_mb")
    p99 = [r["latency_ms"].get("p99") for r in rows]
    dropped = [int(r["recorder_dropped"] or 0) for r in rows]
    out = {
        "coil_rms_last_over_minute5": None if not rms5 else round(rms_last / rms5, 3),
        "pss_growth_minute5_to_last": None if not pss5 else round(pss_last / pss5 - 1.0, 4),
        "latency_p99_worst_minute_ms": max((v for v in p99 if v is not None), default=None),
        "recorder_dropped": max(dropped),
        "seq_gaps": totals["seq_gaps"],
    }
    out["met"] = {
        "coil_rms_within_10pct": out["coil_rms_last_over_minute5"] is not None
        and out["coil_rms_last_over_minute5"] <= 1.10,
        "pss_growth_below_5pct": out["pss_growth_minute5_to_last"] is not None
        and out["pss_growth_minute5_to_last"] < 0.05,
        "latency_p99_never_above_target": out["latency_p99_worst_minute_ms"] is not None
        and out["latency_p99_worst_minute_ms"] <= TARGETS["latency_p99_ms"],
        "recorder_lost_nothing": out["recorder_dropped"] == 0 and out["seq_gaps"] == 0,
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--profile", default="random_smooth")
    parser.add_argument("--out", type=Path, default=Path("out/bench_soak"))
    parser.add_argument("--calibration", type=Path, default=None)
    args = parser.parse_args()
    import time

    demo_start_ns = time.time_ns()
    log = io.StringIO()
    with contextlib.redirect_stdout(log):
        code = run_demo(
            DemoOptions(
                duration_s=args.minutes * 60.0 + 30.0,  # the last minute whole
                profile=args.profile,
                out=args.out,
                calibration_file=args.calibration,
                keep_going=True,
            )
        )
    (args.out / "demo_stdout.txt").write_text(log.getvalue())
    rows, totals = minute_rows(args.out / "run.mcap")
    if rows:
        add_memory(rows, args.out / "memory.json", demo_start_ns, totals["track_start_ns"])
    report = json.loads((args.out / "report.json").read_text())
    print(
        json.dumps(
            {
                "bench": "soak",
                "minutes": args.minutes,
                "profile": args.profile,
                "demo_exit": code,
                "whole_run": {
                    "coil_error": report.get("coil_error", {}).get("position"),
                    "latency": (report.get("latency") or {}).get("end_to_end"),
                    "peak_stack_pss_mb": (report.get("demo") or {}).get("peak_stack_pss_mb"),
                },
                "totals": totals,
                "checks": checks(rows, totals),
                "minutes_table": rows,
            }
        )
    )


if __name__ == "__main__":
    main()
