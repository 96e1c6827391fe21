"""Closed loop in simulation, every service its own process: latency and coil error, with the
head prediction on and off, in the same run (the second run reuses the first run's calibration).

    python tests/bench/closed_loop.py [--duration 30] [--profile random_smooth] [--out out/bench]

Prints one JSON object; each run's full report is in OUT/<run>/report.json.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path

from tmsbot.services.demo.run import TARGETS, DemoOptions, run_demo


def figures(report: dict) -> dict:
    coil = report.get("coil_error") or {}
    e2e = (report.get("latency") or {}).get("end_to_end") or {}
    servo = (report.get("latency") or {}).get("to_servo") or {}
    head = report.get("head_error") or {}
    return {
        "latency_frame_to_joint_command_ms": {
            k: e2e.get(k) for k in ("n", "p50_ms", "p99_ms", "max_ms")
        },
        "latency_frame_to_servo_ms": {k: servo.get(k) for k in ("n", "p50_ms", "p99_ms")},
        "stages_p50_ms": {
            name: stats.get("p50_ms")
            for name, stats in ((report.get("latency") or {}).get("stages") or {}).items()
        },
        "coil_error": {
            "position": coil.get("position"),
            "orientation": coil.get("orientation"),
            "clearance_min_mm": coil.get("clearance_min_mm"),
        },
        "head_error": {"position": head.get("position"), "orientation": head.get("orientation")},
        "safety": (report.get("safety") or {}).get("by_kind"),
        "peak_stack_rss_mb": (report.get("demo") or {}).get("peak_stack_rss_mb"),
        "failure": (report.get("demo") or {}).get("failure"),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--profile", default="random_smooth")
    parser.add_argument("--out", type=Path, default=Path("out/bench_closed_loop"))
    args = parser.parse_args()
    result: dict = {
        "bench": "closed_loop",
        "duration_s": args.duration,
        "profile": args.profile,
        "targets": TARGETS,
    }
    calibration = None
    for name, prediction in (("prediction_on", True), ("prediction_off", False)):
        out = args.out / name
        log = io.StringIO()
        with contextlib.redirect_stdout(log):
            code = run_demo(
                DemoOptions(
                    duration_s=args.duration,
                    profile=args.profile,
                    out=out,
                    prediction=prediction,
                    calibration_file=calibration,
                )
            )
        report_path = out / "report.json"
        report = json.loads(report_path.read_text()) if report_path.exists() else {}
        result[name] = {"exit_code": code, **figures(report)}
        if calibration is None and (out / "calibration.json").exists():
            calibration = args.out / "calibration.json"
            calibration.write_bytes((out / "calibration.json").read_bytes())
    print(json.dumps(result))


if __name__ == "__main__":
    main()
