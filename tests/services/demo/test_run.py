"""Tests of services/demo/run.py's verdict and stop on SIGTERM, and services/demo/operator.py's
calibration progress."""

from __future__ import annotations

import io

import pytest

from tmsbot.services.demo.operator import CalibrationProgress
from tmsbot.services.demo.run import print_summary

MET = {
    "coil_error": {"position": {"rms_mm": 0.6, "max_mm": 2.1}, "orientation": {"rms_deg": 0.3}},
    "head_error": {"position": {"rms_mm": 0.15}, "orientation": {"rms_deg": 0.18}},
    "latency": {"end_to_end": {"p50_ms": 14.0, "p99_ms": 24.0}},
    "safety": {"by_kind": {"stale": 3}},
}


def test_summary_met_and_each_failing_reason_named():
    stream = io.StringIO()
    assert print_summary(MET, stream) == []
    assert "targets met" in stream.getvalue()
    stopped = MET | {"safety": {"by_kind": {"protective_stop": 1, "contact": 2}}}
    stream = io.StringIO()
    missed = print_summary(stopped, stream)
    assert [c.name for c in missed] == ["contact", "protective stop"]
    assert "targets NOT met: contact 2 events > 0 events" in stream.getvalue()


def test_summary_with_missing_figures_does_not_crash():
    stream = io.StringIO()
    missed = print_summary({"latency": {"end_to_end": {"p50_ms": None, "p99_ms": None}}}, stream)
    assert {c.name for c in missed} >= {"latency p50", "latency p99", "coil error max"}
    assert "n/a" in stream.getvalue()


def test_calibration_progress_follows_the_calibrator_log(tmp_path):
    log = tmp_path / "calibrator.log"
    progress = CalibrationProgress(log)
    assert progress.poll() is None  # no file yet
    log.write_text(
        "x INFO event=pose i=1 n=36 status=ok rms_mm=0.30 reproj_px=0.1 ordering=as_found\n"
        "x INFO event=pose i=2 n=36 status=ok rms_mm=0.40 reproj_px=0.1 ordering=as_found\n"
        "x INFO event=pose i=3 n=36 status=no_board replaced=1/8 rea"  # a line still written
    )
    assert progress.poll() == "calibration pose 2 of 36 (ok), board fit RMS so far 0.35 mm"
    with log.open("a") as stream:
        stream.write("son='x'\n")
    assert progress.poll() == "calibration pose 3 of 36 (no_board), board fit RMS so far 0.35 mm"
    assert progress.poll() is None


def _pids_on(endpoint: str) -> list[int]:
    """Processes whose command line or environment names ``endpoint`` (the demo's router)."""
    import os

    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        for part in ("cmdline", "environ"):
            try:
                with open(f"/proc/{entry}/{part}", "rb") as f:
                    if endpoint.encode() in f.read():
                        found.append(int(entry))
                        break
            except OSError:  # gone meanwhile, or not ours to read
                continue
    return found


@pytest.mark.slow
@pytest.mark.e2e
def test_sigterm_stops_the_demo_and_every_process_it_started(processes, tmp_path):
    """A job runner's timeout sends SIGTERM: the demo stops its stack, as on Ctrl-C, and
    leaves no process behind (before, its processes ran on, the simulator at real-time
    priority taking 1.5 cores)."""
    import re
    import signal
    import time

    from support import wait_until

    demo = processes.tmsbot("demo", "--duration", "60", "--out", str(tmp_path / "demo"))
    lines: list[str] = []
    endpoint = None
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        line = demo.stdout.readline().decode()
        if not line:
            break
        lines.append(line)
        found = re.search(r"router (tcp/127\.0\.0\.1:\d+)", line)
        endpoint = found.group(1).removeprefix("tcp/") if found else endpoint
        if "services up" in line:
            break
    assert endpoint is not None and "services up" in lines[-1], "".join(lines)
    started = _pids_on(endpoint)
    assert len(started) >= 8, started  # the router and the services
    demo.send_signal(signal.SIGTERM)
    out = demo.communicate(timeout=60)[0].decode()
    assert "stopping the stack" in out, out
    assert wait_until(lambda: not _pids_on(endpoint), timeout_s=10), _pids_on(endpoint)
