"""Tests of services/recorder/node.py: real recorder and publisher processes on loopback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tmsbot.schemas import DepthFrame
from tmsbot.services.recorder.admission import LIVELINESS_TOPIC
from tmsbot.services.recorder.reader import RecordingReader
from tmsbot.services.recorder.report import build_report

from support import Processes, free_port, tmsbot_command, wait_until

SCRIPT = Path(__file__).with_name("publisher_script.py")
# The recorder listens and connects to nothing: never a stray router on the default port.
ISOLATED = {"TMSBOT_BUS_CONNECT": "[]", "TMSBOT_BUS_MULTICAST_SCOUTING": "false"}


def start_recorder(processes: Processes, path: Path, port: int) -> subprocess.Popen:
    return processes.start(
        [
            *tmsbot_command(),
            "run",
            "recorder",
            "--set",
            f"path={path}",
            "--set",
            "flush_period_s=0.2",
            "-l",
            f"tcp/127.0.0.1:{port}",
        ],
        env=ISOLATED,
    )


def run_publisher(
    processes: Processes, port: int, mode: str, amount: float, stdout=subprocess.PIPE
) -> subprocess.Popen:
    return processes.start(
        [sys.executable, str(SCRIPT), str(port), mode, str(amount)],
        stdout=stdout,
        stderr=subprocess.PIPE,
        text=True,
    )


def sent_lines(stdout: str) -> list[dict]:
    return [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]


@pytest.mark.slow
def test_records_a_multi_process_run(tmp_path, processes):
    port = free_port()
    path = tmp_path / "run.mcap"
    recorder = start_recorder(processes, path, port)
    publisher = run_publisher(processes, port, "chain", 60)
    out, err = publisher.communicate(timeout=60)
    assert publisher.returncode == 0, err[-2000:]
    time.sleep(0.5)
    recorder.send_signal(signal.SIGTERM)
    log, _ = recorder.communicate(timeout=20)
    log = log.decode(errors="replace")
    assert recorder.returncode == 0, log[-3000:]
    assert "event=recorder_done" in log and "dropped=0" in log, log[-3000:]

    sent = [m for m in sent_lines(out) if "key" in m]
    reader = RecordingReader(path)
    recorded = list(reader.messages())
    assert reader.finished and not reader.truncated
    assert reader.metadata["tmsbot"]["rig"] == "bench"
    assert reader.metadata["tmsbot"]["tmsbot_version"]
    ours = [m for m in recorded if not m.key.endswith("/health")]
    report = build_report((m.key, m.log_time_ns, m.payload) for m in ours)
    # The sessions' liveliness tokens are recorded among the samples; with them and the
    # publishers, the report takes every valid message (one session per key, no contest).
    tokens = [json.loads(m.payload) for m in recorded if m.key == LIVELINESS_TOPIC]
    assert any(t["alive"] and "/alive/" in t["token"] for t in tokens), tokens
    attributed = build_report((m.key, m.log_time_ns, m.payload, m.publisher) for m in ours)
    assert attributed["admission"]["refused_by_kind"] == {"invalid": 1}
    assert attributed["admission"]["contested"] == [] and "verdict" not in attributed

    # Counts per key, as the publisher sent them (the invalid one included).
    expected: dict[str, int] = {}
    for m in sent:
        expected[m["key"]] = expected.get(m["key"], 0) + 1
    assert {k: v["count"] for k, v in report["keys"].items()} == expected
    depth_key = "tmsbot/bench/camera/depth"
    assert report["keys"][depth_key]["invalid"] == 1
    assert report["keys"]["tmsbot/bench/head_tracker/pose"]["gaps"] == 6  # 60 frames, 1 in 10
    assert report["gaps_total"] == 6

    # Latencies computed here from the messages as sent.
    by_key: dict[str, dict[int, int]] = {}
    for m in sent:
        if m["payload"] is None:
            continue
        h = json.loads(m["payload"])["header"]
        by_key.setdefault(m["key"].split("/", 2)[2], {})[h["source_stamp_ns"]] = h["sent_ns"]
    commands = by_key["ik_solver/joint_command"]
    e2e = np.array([sent - src for src, sent in commands.items()]) / 1e6
    end = report["latency"]["end_to_end"]
    assert end["n"] == 60
    np.testing.assert_allclose(end["p50_ms"], np.percentile(e2e, 50), atol=1e-3)
    np.testing.assert_allclose(end["p99_ms"], np.percentile(e2e, 99), atol=1e-3)
    pose, goal = by_key["head_tracker/pose"], by_key["motion_compensator/goal"]
    hop = np.array([goal[s] - pose[s] for s in pose]) / 1e6
    stage = report["latency"]["stages"]["head_tracker/pose -> motion_compensator/goal"]
    assert stage["n"] == 54
    np.testing.assert_allclose(stage["max_ms"], hop.max(), atol=1e-3)
    # Payloads are stored byte for byte as received.
    recorded_payloads = [m.payload for m in ours if m.key == depth_key]
    sent_payloads = [m["payload"].encode() for m in sent if m["key"] == depth_key and m["payload"]]
    assert recorded_payloads[:-1] == sent_payloads
    # Every bus message names its publisher (zenoh's source id: one per key, all in the
    # publisher process's session); the raw invalid one was sent without one.
    for k in expected:
        named = {m.publisher for m in ours if m.key == k and m.publisher != "anonymous"}
        assert len(named) == 1 and "" not in named, (k, named)
    assert {m.publisher for m in ours if m.key == depth_key} - {"anonymous"}


@pytest.mark.slow
def test_sigkill_keeps_every_completed_chunk(tmp_path, processes):
    port = free_port()
    path = tmp_path / "killed.mcap"
    recorder = start_recorder(processes, path, port)
    sent_file = tmp_path / "sent.jsonl"
    with open(sent_file, "w") as sink:
        publisher = run_publisher(processes, port, "steady", 8, stdout=sink)
    assert wait_until(lambda: "ready" in sent_file.read_text()[:200], 30.0)
    time.sleep(3.0)
    os.kill(recorder.pid, signal.SIGKILL)
    kill_ns = time.time_ns()
    recorder.wait(timeout=10)
    _, err = publisher.communicate(timeout=30)
    assert publisher.returncode == 0, err[-2000:]
    sent = [m for m in sent_lines(sent_file.read_text()) if "key" in m]

    reader = RecordingReader(path)
    recorded = [m for m in reader.messages() if m.key == "tmsbot/bench/camera/depth"]
    assert not reader.finished
    assert reader.chunks >= 2
    frames = [DepthFrame.from_json(m.payload) for m in recorded]  # none corrupt
    seqs = [f.header.seq for f in frames]
    assert seqs == list(range(len(seqs)))  # in order, from the first, no hole
    # Everything published more than ~1 chunk period (0.2 s, plus slack for a loaded machine)
    # before the kill is in the file.
    before = [
        m for m in sent if json.loads(m["payload"])["header"]["sent_ns"] < kill_ns - 1_500_000_000
    ]
    assert len(before) > 100
    assert len(seqs) >= len(before)
    assert [m.payload for m in recorded[: len(before)]] == [m["payload"].encode() for m in before]


def test_recorder_cli_is_mounted():
    result = subprocess.run(
        [*tmsbot_command(), "record", "--help"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0
    assert "--duration" in result.stdout
