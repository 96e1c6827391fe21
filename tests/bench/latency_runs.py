"""Latency over several fresh demo runs: the distribution, with its worst run, per stage.

    python tests/bench/latency_runs.py [--runs 5] [--duration 60] [--sched stack|nice|rt]
        [--stack deploy/stack_composed.toml] [--calibration FILE] [--out out/bench_latency]

Each run is a whole ``tmsbot demo`` (every service its own, new process). The first run
calibrates unless ``--calibration`` is given; the others reuse its calibration, so every run
tracks for ``--duration`` s and the figure is about the loop, not the calibration. ``--sched``
chooses the stack's scheduling: ``stack`` as deploy/stack.toml says, ``nice`` every real-time
class replaced by its nice level, ``rt`` the chain at SCHED_FIFO (see RT_CHAIN). Timing on a
2-core machine moves 20-30 % run to run: read the spread and the worst run, not the best.

Prints one JSON object: the machine, per run (exit code, end-to-end p50/p99/max of depth frame
stamp -> joint command, stage p50s, coil error, safety events), and over runs (min, median,
max of each, and how many runs met the targets).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import statistics
import tomllib
from pathlib import Path

from tmsbot.services.demo.run import TARGETS, DemoOptions, run_demo
from tmsbot.services.recorder.targets import check_targets
from tmsbot.services.supervisor.config import default_stack_file

#: ``--sched rt``: the simulator stands for hardware and runs first, then the chain from depth
#: frame to joint command; router between them (every hop passes it); the rest stays SCHED_OTHER.
RT_CHAIN = {
    "sim": 60,
    "router": 55,
    "camera": 50,
    "head-tracker": 50,
    "motion-compensator": 50,
    "ik-solver": 50,
    "robot-driver": 50,
}


def stack_variant(sched: str, out: Path, base: Path | None = None) -> Path:
    """A copy of ``base`` (deploy/stack.toml) with the scheduling of ``sched`` (module doc);
    a composed process takes the priority of its first service."""
    base = base or default_stack_file()
    text = base.read_text()
    if sched == "stack":
        return base
    from tmsbot.services.supervisor.stack import parse_stack

    parse_stack(text)  # the original must be valid before it is rewritten
    raw = tomllib.loads(text)
    for proc in raw["process"]:
        command = proc["command"]
        words = command.split() if isinstance(command, str) else command
        name = words[2] if words[:2] == ["tmsbot", "run"] and len(words) > 2 else proc["name"]
        if sched == "rt" and name in RT_CHAIN:
            proc |= {"sched": "fifo", "rt_priority": RT_CHAIN[name]}
        else:
            proc |= {"sched": "other", "rt_priority": 0}
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"stack_{sched}.toml"
    path.write_text(_toml(raw))
    parse_stack(path.read_text(), str(path))
    return path


def _toml(raw: dict) -> str:
    """The few TOML shapes a stack file has (tables, arrays of tables, inline tables)."""

    def value(v) -> str:
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    out = []
    for table, body in raw.items():
        if table == "process":
            continue
        simple = {k: v for k, v in body.items() if not isinstance(v, dict)}
        out.append(f"[{table}]")
        out += [f"{k} = {value(v)}" for k, v in simple.items()]
        for sub, sub_body in body.items():
            if isinstance(sub_body, dict):
                out.append(f"[{table}.{sub}]")
                out += [f"{k} = {value(v)}" for k, v in sub_body.items()]
    for proc in raw["process"]:
        out.append("[[process]]")
        out += [f"{k} = {value(v)}" for k, v in proc.items()]
    return "\n".join(out) + "\n"


def run_figures(report: dict, code: int) -> dict:
    latency = report.get("latency") or {}
    e2e = latency.get("end_to_end") or {}
    coil = report.get("coil_error") or {}
    return {
        "exit_code": code,
        "e2e_p50_ms": e2e.get("p50_ms"),
        "e2e_p99_ms": e2e.get("p99_ms"),
        "e2e_max_ms": e2e.get("max_ms"),
        "n_frames": e2e.get("n"),
        "stages_p50_ms": {k: v.get("p50_ms") for k, v in (latency.get("stages") or {}).items()},
        "coil_rms_mm": (coil.get("position") or {}).get("rms_mm"),
        "coil_max_mm": (coil.get("position") or {}).get("max_mm"),
        "coil_rms_deg": (coil.get("orientation") or {}).get("rms_deg"),
        "safety": (report.get("safety") or {}).get("by_kind"),
        "camera_relay_own_p50_ms": (latency.get("camera_relay_own") or {}).get("p50_ms"),
        "targets_missed": [c.describe() for c in check_targets(report) if not c.met]
        if report
        else ["no report"],
    }


def spread(values: list) -> dict | None:
    v = [x for x in values if x is not None]
    if not v:
        return None
    return {"min": min(v), "median": statistics.median(v), "max": max(v), "n": len(v)}


def machine() -> dict:
    model = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return {
        "cpus": os.cpu_count(),
        "cpu_model": model,
        "kernel": platform.release(),
        "python": platform.python_version(),
        "root": os.geteuid() == 0,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--profile", default="random_smooth")
    parser.add_argument("--sched", choices=["stack", "nice", "rt"], default="stack")
    parser.add_argument("--stack", type=Path, default=None, help="base launch spec")
    parser.add_argument("--calibration", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=Path("out/bench_latency"))
    args = parser.parse_args()
    stack_file = stack_variant(args.sched, args.out, args.stack)
    calibration = args.calibration
    runs = []
    for i in range(args.runs):
        out = args.out / f"run{i}"
        with contextlib.redirect_stdout(io.StringIO()):
            code = run_demo(
                DemoOptions(
                    duration_s=args.duration,
                    profile=args.profile,
                    out=out,
                    stack_file=stack_file,
                    calibration_file=calibration,
                    seed=i,
                )
            )
        path = out / "report.json"
        runs.append(run_figures(json.loads(path.read_text()) if path.exists() else {}, code))
        if calibration is None and (out / "calibration.json").exists():
            calibration = args.out / "calibration.json"
            calibration.write_bytes((out / "calibration.json").read_bytes())
    stages = sorted({s for r in runs for s in r["stages_p50_ms"]})
    met = [
        r["e2e_p50_ms"] is not None
        and r["e2e_p50_ms"] <= TARGETS["latency_p50_ms"]
        and r["e2e_p99_ms"] <= TARGETS["latency_p99_ms"]
        for r in runs
    ]
    print(
        json.dumps(
            {
                "bench": "latency_runs",
                "machine": machine(),
                "sched": args.sched,
                "stack_file": str(stack_file),
                "duration_s": args.duration,
                "profile": args.profile,
                "targets": {k: TARGETS[k] for k in ("latency_p50_ms", "latency_p99_ms")},
                "runs": runs,
                "over_runs": {
                    "e2e_p50_ms": spread([r["e2e_p50_ms"] for r in runs]),
                    "e2e_p99_ms": spread([r["e2e_p99_ms"] for r in runs]),
                    "coil_max_mm": spread([r["coil_max_mm"] for r in runs]),
                    "stages_p50_ms": {
                        s: spread([r["stages_p50_ms"].get(s) for r in runs]) for s in stages
                    },
                    "camera_relay_own_p50_ms": spread([r["camera_relay_own_p50_ms"] for r in runs]),
                    "runs_meeting_latency_targets": f"{sum(met)} of {len(runs)}",
                    "runs_meeting_every_target": (
                        f"{sum(not r['targets_missed'] for r in runs)} of {len(runs)}"
                    ),
                },
            }
        )
    )


if __name__ == "__main__":
    main()
