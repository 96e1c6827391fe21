"""Issue 30's flood, as a user would meet it: ``tmsbot demo --open`` while a second session
(tests/faults/hostile.py: plain zenoh, no tmsbot code) sends mutated copies of real messages on
every input key for 15 s of the tracking. The record must not be rewritten by it: the demo's
report.json keeps the targets (coil RMS <= 1 mm, max <= 3 mm, head tracking <= 0.5 mm /
0.25 deg), the coil window is the true tracking phase, every forged message that reached the
recorder is refused (counted by key and kind in the report's ``admission``), each key is taken
from one session, and the demo exits 0. And on the default, secured demo: the camera's own
password used from a second session is refused as a second publisher, the report unchanged.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from tmsbot.services.recorder.reader import RecordingReader

from support import REPO

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

HOSTILE = REPO / "tests" / "faults" / "hostile.py"
TRACK_S = 25.0
FLOOD_S = 15.0


@dataclass
class Run:
    """A demo run with an intruder started once it tracks: exit codes and outputs."""

    out: Path
    code: int
    text: str
    intruder_code: int
    intruder_out: str
    intruder_err: str


def demo_with_intruder(out: Path, demo_args: list[str], intruder, env=None) -> Run:
    """``tmsbot demo --keep-going --out OUT DEMO_ARGS``; at "on target: tracking" it starts
    ``intruder(endpoint)`` (an argv). --keep-going: latency on a loaded 2-core machine is not
    these tests' to judge (their figures are printed); a contested record still exits 4."""
    demo = subprocess.Popen(
        [sys.executable, "-m", "tmsbot.services.cli", "demo", "--keep-going", "--out", str(out),
         *demo_args],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=None if env is None else {**os.environ, **env},
    )  # fmt: skip
    proc = None
    lines: list[str] = []
    try:
        port = None
        for line in demo.stdout:
            lines.append(line)
            if port is None and (found := re.search(r"router tcp/127\.0\.0\.1:(\d+)", line)):
                port = found.group(1)
            if proc is None and "on target: tracking" in line:
                assert port is not None, "".join(lines)
                proc = subprocess.Popen(
                    intruder(f"tcp/127.0.0.1:{port}"),
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                )  # fmt: skip
        demo.wait(timeout=600)
        assert proc is not None, "the demo never tracked: " + "".join(lines[-40:])
        intruder_out, intruder_err = proc.communicate(timeout=60)
    finally:
        for p in (demo, proc):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    return Run(out, demo.returncode, "".join(lines), proc.returncode, intruder_out, intruder_err)


@pytest.fixture(scope="module")
def flood_run(tmp_path_factory) -> Run:
    def hostile(endpoint: str) -> list[str]:
        return [sys.executable, str(HOSTILE), "--connect", endpoint, "--rig", "demo",
                "--duration", str(FLOOD_S), "--warmup", "2"]  # fmt: skip

    out = tmp_path_factory.mktemp("flood") / "run"
    return demo_with_intruder(out, ["--open", "--duration", str(TRACK_S)], hostile)


def test_a_flood_from_a_second_session_leaves_the_record_as_a_quiet_runs(flood_run):
    out = flood_run.out
    assert flood_run.intruder_code == 0, flood_run.intruder_err[-2000:]
    assert flood_run.code == 0, flood_run.text[-4000:]
    sent = json.loads(flood_run.intruder_out.strip().splitlines()[-1])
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


THIEF = """
import json, queue, sys, time, zenoh
endpoint, env_file, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
login = dict(line.strip().split("=", 1) for line in open(env_file) if "=" in line)
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("transport/auth/usrpwd", json.dumps(
    {"user": login["TMSBOT_BUS_USER"], "password": login["TMSBOT_BUS_PASSWORD"]}))
frames, sent = queue.Queue(), 0
with zenoh.open(conf) as session:
    pub = session.declare_publisher("tmsbot/demo/camera/depth")
    session.declare_subscriber("tmsbot/demo/sim/depth", lambda s: frames.put(s.payload.to_bytes()))
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            pub.put(frames.get(timeout=0.1))
            sent += 1
        except queue.Empty:
            pass
print(json.dumps({"sent": sent}))
"""


def test_the_cameras_password_from_a_second_session_changes_nothing(flood_run, tmp_path):
    """The default (secured) demo, with the flood run's calibration; while it tracks, a second
    session logs in with the camera's password (from the state folder the first start made)
    and relays the simulator's frames onto ``camera/depth``, as the camera does: valid, fresh
    frames. Every one is refused as a second publisher (the camera's session holds the key);
    the report keeps its figures, takes the key from one session, and the demo exits 0."""
    state = tmp_path / "state"
    calibration = flood_run.out / "calibration.json"
    assert calibration.exists(), "the flood run calibrated nothing"

    def thief(endpoint: str) -> list[str]:
        return [sys.executable, "-c", THIEF, endpoint, str(state / "secrets" / "camera.env"), "12"]

    run = demo_with_intruder(
        tmp_path / "run", ["--duration", "20", "--calibration", str(calibration)], thief,
        env={"TMSBOT_STATE_DIR": str(state)},
    )  # fmt: skip
    out = run.out
    assert "secured bus" in run.text
    assert run.intruder_code == 0, run.intruder_err[-2000:]
    assert run.code == 0, run.text[-4000:]
    relayed = json.loads(run.intruder_out.strip().splitlines()[-1])["sent"]
    assert relayed > 200, relayed  # ~30 frames a second for 12 s
    report = json.loads((out / "report.json").read_text())
    coil, head, admission = report["coil_error"], report["head_error"], report["admission"]
    assert "verdict" not in report and admission["contested"] == []
    assert coil["position"]["rms_mm"] <= 1.0 and coil["position"]["max_mm"] <= 3.0, coil
    assert head["position"]["rms_mm"] <= 0.5 and head["orientation"]["rms_deg"] <= 0.25, head
    depth = "tmsbot/demo/camera/depth"
    forged = sum(
        1
        for m in RecordingReader(out / "run.mcap").messages()
        if m.key == depth and m.publisher == "anonymous"
    )
    assert forged >= 0.9 * relayed, (forged, relayed)
    assert admission["refused"][depth].get("second_publisher", 0) >= forged, admission["refused"]
    assert admission["sessions"][depth] == 1
    print(
        json.dumps(
            {
                "relayed": relayed,
                "recorded": forged,
                "refused": admission["refused"][depth],
                "coil_mm": [coil["position"]["rms_mm"], coil["position"]["max_mm"]],
                "head": [head["position"]["rms_mm"], head["orientation"]["rms_deg"]],
            }
        )
    )
