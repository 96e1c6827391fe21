"""Issue 30's flood, as a user would meet it: ``tmsbot demo --open`` while a second session
(tests/faults/hostile.py: plain zenoh, no tmsbot code) sends mutated copies of real messages on
every input key for 15 s of the tracking. The record must not be rewritten by it: the demo's
report.json keeps the targets (coil RMS <= 1 mm, max <= 3 mm, head tracking <= 0.5 mm /
0.25 deg), the coil window is the true tracking phase, every forged message that reached the
recorder is refused (counted by key and kind in the report's ``admission``), each key is taken
from one session, and the demo exits 0.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time

import pytest

from tmsbot.services.recorder.reader import RecordingReader

from support import REPO

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

HOSTILE = REPO / "tests" / "faults" / "hostile.py"
TRACK_S = 25.0
FLOOD_S = 15.0


def test_a_flood_from_a_second_session_leaves_the_record_as_a_quiet_runs(tmp_path):
    out = tmp_path / "run"
    # --keep-going: latency on a loaded 2-core machine is not this test's to judge (its figures
    # are printed); a contested record would still exit non-zero.
    demo = subprocess.Popen(
        [sys.executable, "-m", "tmsbot.services.cli", "demo", "--open", "--keep-going",
         "--duration", str(TRACK_S), "--out", str(out)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    hostile = None
    lines: list[str] = []
    try:
        port = None
        for line in demo.stdout:
            lines.append(line)
            if port is None and (found := re.search(r"router tcp/127\.0\.0\.1:(\d+)", line)):
                port = found.group(1)
            if hostile is None and "on target: tracking" in line:
                assert port is not None, "".join(lines)
                hostile = subprocess.Popen(
                    [sys.executable, str(HOSTILE), "--connect", f"tcp/127.0.0.1:{port}",
                     "--rig", "demo", "--duration", str(FLOOD_S), "--warmup", "2"],
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                )  # fmt: skip
        demo.wait(timeout=600)
        assert hostile is not None, "the demo never tracked: " + "".join(lines[-40:])
        sent_out, sent_err = hostile.communicate(timeout=60)
    finally:
        for proc in (demo, hostile):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    text = "".join(lines)
    assert hostile.returncode == 0, sent_err[-2000:]
    assert demo.returncode == 0, text[-4000:]
    sent = json.loads(sent_out.strip().splitlines()[-1])
    assert sent["sent"] > 1000, sent
    report = json.loads((out / "report.json").read_text())
    coil, head = report["coil_error"], report["head_error"]
    admission = report["admission"]

    # The figures of a quiet run.
    assert "verdict" not in report and admission["contested"] == []
    assert coil["position"]["rms_mm"] <= 1.0 and coil["position"]["max_mm"] <= 3.0, coil
    assert coil["orientation"]["rms_deg"] <= 0.5, coil
    assert head["position"]["rms_mm"] <= 0.5 and head["orientation"]["rms_deg"] <= 0.25, head
    # The coil window is the tracking phase (forged tracking goals stamped anywhere did not
    # stretch it): as long as the tracking, and the one track phase.
    lo, hi = coil["window_ns"]
    assert abs((hi - lo) / 1e9 - TRACK_S) < 2.0, (lo, hi)
    assert [p["name"] for p in report["phases"]].count("track") == 1, report["phases"]
    assert not {"contact", "protective_stop"} & set(report["safety"]["by_kind"])

    # Every forged message the recorder took is refused: the flood's session sent no source
    # info (one anonymous publisher); no key was taken from more than one session.
    anonymous: dict[str, int] = {}
    for m in RecordingReader(out / "run.mcap").messages():
        if m.publisher == "anonymous" and m.key.startswith("tmsbot/demo/"):
            anonymous[m.key] = anonymous.get(m.key, 0) + 1
    flooded = {f"tmsbot/demo/{name}" for name, kinds in sent["per_key"].items() if kinds}
    assert flooded and set(anonymous) <= flooded | {"tmsbot/demo/operator/estop"}, anonymous
    refused = admission["refused"]
    short = {k: (n, sum(refused.get(k, {}).values())) for k, n in anonymous.items()
             if sum(refused.get(k, {}).values()) < n}  # fmt: skip
    assert not short, f"forged messages taken (key: recorded, refused): {short}"
    assert sum(anonymous.values()) >= 0.5 * sent["sent"], (sum(anonymous.values()), sent)
    assert all(n == 1 for n in admission["sessions"].values()), admission["sessions"]
    print(
        json.dumps(
            {
                "flood": {k: sent[k] for k in ("sent", "rate_hz", "duration_s")},
                "recorded_forged": sum(anonymous.values()),
                "refused_by_kind": admission["refused_by_kind"],
                "coil_mm": [coil["position"]["rms_mm"], coil["position"]["max_mm"]],
                "coil_deg_rms": coil["orientation"]["rms_deg"],
                "head": [head["position"]["rms_mm"], head["orientation"]["rms_deg"]],
                "window_s": round((hi - lo) / 1e9, 2),
                "latency_p50_p99_ms": [
                    report["latency"]["end_to_end"]["p50_ms"],
                    report["latency"]["end_to_end"]["p99_ms"],
                ],
                "t": time.strftime("%H:%M:%S"),
            }
        )
    )
