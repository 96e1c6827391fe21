"""Hostile input (issue 21): a 30 s flood of absurd, stale, replayed and oversized messages on
every input key, from a plain zenoh process (hostile.py, no tmsbot code), while the coil tracks.

Judged as the issue's "done when" says: coil RMS <= 1 mm and max <= 3 mm over the flood, no
contact and no protective stop, every service alive, peak stack memory < 2 GB, every refused
message counted by key and kind (in the heartbeats, and as safety events once per change), and
tracking going on after it.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import psutil
import pytest
from fault_stack import now_ns
from inject import MUST_REFUSE, SUBSCRIBED, refused_counts

pytestmark = [pytest.mark.faults, pytest.mark.slow]

HOSTILE = Path(__file__).with_name("hostile.py")
FLOOD_S = 30.0
#: Quiet tracking measured just before the flood, for comparison (the same figures).
BASELINE_S = 10.0
#: Keys whose values keep the stamp they were made at: an old stamp is no refusal there.
AGELESS = ("calibrator/result", "motion_compensator/target")
#: Keys whose model has no header: stamp mutations fail validation instead.
HEADERLESS = ("camera/intrinsics",)
#: The runtime's quiet time before a refusal is over (services/service.py RefusalEvents).
QUIET_S = 2.0


def expected_refusals(name: str, sent: dict[str, int]) -> Counter:
    """How many refusals of each kind the mutations ``sent`` on key ``name`` must cause."""
    out: Counter = Counter()
    for mutation, n in sent.items():
        kind = MUST_REFUSE.get(mutation)
        if kind is None or mutation == "oversized":
            continue  # may pass (duplicates, replays, a missing optional field); 8 MB: see below
        if mutation.startswith("stamp_") or mutation == "missing_header":
            if name in HEADERLESS:
                kind = "invalid"
            elif name in AGELESS and kind == "stale":
                continue
        out[kind] += n
    return out


def stack_memory_bytes(stack) -> tuple[int, int]:
    """(PSS, RSS) summed over every stack process (supervised processes and their children).

    PSS (proportional set size) counts a page shared by k processes as 1/k in each, so its sum
    is the memory the stack holds; the RSS sum counts every shared library (numpy, scipy,
    zenoh, open3d) and shared-memory buffer once per process: ~450 MB more for this stack.
    """
    pss = rss = 0
    for member in stack.supervisor.table.values():
        if member.pid is None:
            continue
        try:
            proc = psutil.Process(member.pid)
            for p in (proc, *proc.children(recursive=True)):
                info = p.memory_full_info()
                pss, rss = pss + info.pss, rss + info.rss
        except psutil.NoSuchProcess:
            continue
    return pss, rss


def stack_cpu_s(stack) -> dict[str, float]:
    """CPU seconds (user + system) used so far by each stack process and its children."""
    out = {}
    for name, member in stack.supervisor.table.items():
        try:
            proc = psutil.Process(member.pid)
            out[name] = sum(sum(p.cpu_times()[:2]) for p in (proc, *proc.children(True)))
        except (psutil.NoSuchProcess, TypeError, ValueError):
            continue
    return out


def coil_errors_mm(stack, t0_ns: int, t1_ns: int) -> tuple[float, float]:
    """RMS and max of the true coil error (mm) between two wall-clock times."""
    errors = np.array(
        [e for _, _, _, e, _ in stack.watch.since("truth", t0_ns, t1_ns) if e is not None]
    )
    if not errors.size:
        return math.nan, math.nan
    return float(np.sqrt(np.mean(errors**2))), float(errors.max())


def test_hostile_flood_on_every_input_key(stack, record):
    row, t0 = stack.begin("hostile flood 30 s, every input key")
    cpu_quiet = stack_cpu_s(stack)
    time.sleep(BASELINE_S)
    quiet_rms_mm, quiet_max_mm = coil_errors_mm(stack, t0, now_ns())
    cpu_start = stack_cpu_s(stack)
    load_before = psutil.getloadavg()[0]
    before = refused_counts(stack)
    peak = list(stack_memory_bytes(stack))  # [PSS, RSS]
    baseline_mb = peak[0] / 1e6
    done = threading.Event()

    def sample_memory() -> None:
        while not done.is_set():
            pss, rss = stack_memory_bytes(stack)
            peak[0], peak[1] = max(peak[0], pss), max(peak[1], rss)
            time.sleep(0.2)

    sampler = threading.Thread(target=sample_memory, daemon=True)
    sampler.start()
    proc = subprocess.Popen(
        [sys.executable, str(HOSTILE), "--connect", f"tcp/127.0.0.1:{stack.port}",
         "--rig", stack.rig, "--duration", str(FLOOD_S), "--warmup", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        out, err = proc.communicate(timeout=FLOOD_S + 60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        done.set()
        sampler.join(timeout=2)
    assert proc.returncode == 0, err[-2000:]
    report = json.loads(out.strip().splitlines()[-1])
    t_flood, t_end = report["start_ns"], report["end_ns"]  # the flood itself, warm-up left out
    time.sleep(2.5)  # two heartbeats carry the counts
    after = refused_counts(stack)
    row = record(stack.finish(row, t_flood, t_end))

    # The coil over the flood, against the simulator's truth; CPU per process, quiet vs flood.
    rms_mm, max_mm = coil_errors_mm(stack, t_flood, t_end)
    cpu_end = stack_cpu_s(stack)
    cpu_pct = {
        name: (
            round(100 * (cpu_start[name] - cpu_quiet[name]) / BASELINE_S),
            round(100 * (cpu_end[name] - cpu_start[name]) / (report["duration_s"] + 3)),
        )
        for name in cpu_end
        if name in cpu_start and name in cpu_quiet
    }
    events = stack.watch.since("safety", t_flood, t_end + int(2.5e9))
    stops = [e for _, e in events if e.kind == "protective_stop" and e.action == "stop"]
    contacts = stack.contacts(t_flood, t_end + int(2.5e9))

    # Every refusal counted, by key and kind, by every service that subscribes to the key.
    missing = []
    table: dict[tuple[str, str], dict[str, int]] = {}
    for name, sent in report["per_key"].items():
        want = expected_refusals(name, sent)
        full = f"tmsbot/{stack.rig}/{name}"
        for service in SUBSCRIBED.get(name, []):
            got = Counter(after.get(service, {}).get(full, {}))
            got.subtract(before.get(service, {}).get(full, {}))
            table[(service, name)] = dict(+got)
            # Sizes are checked first, on zenoh's thread: every "large" payload is counted. An
            # 8 MB one is dropped by the router's zenoh (max_message_size) when it travels
            # over TCP, or arrives (and is counted) when zenoh hands it over in shared memory
            # between local processes, where no message size applies.
            large, huge = sent.get("large", 0), sent.get("oversized", 0)
            if not large <= got["oversized"] <= large + huge:
                missing.append((service, name, "oversized", got["oversized"], (large, huge)))
            for kind, n in want.items():
                if kind != "oversized" and got[kind] + got["overflow"] < n:
                    missing.append((service, name, kind, got[kind], n))
    # ... and announced as safety events (source: the service), once per change: a few per
    # (service, key, kind), not one per message.
    announced = Counter(
        (e.source, e.detail.removeprefix("second publisher on ").split(":")[0], e.kind)
        for _, e in events
        if e.action == "refuse"
    )
    unannounced = [
        (service, name, kind)
        for (service, name), kinds in table.items()
        for kind in kinds
        if (service.replace("_", "-"), f"tmsbot/{stack.rig}/{name}", kind) not in announced
    ]
    most_events = max(announced.values(), default=0)

    row.note = (
        f"{report['sent']} sent at {report['rate_hz']:.0f}/s; coil RMS {rms_mm:.2f} max "
        f"{max_mm:.2f} mm (quiet {quiet_rms_mm:.2f}/{quiet_max_mm:.2f}); peak "
        f"{peak[0] / 1e6:.0f} MB PSS, {peak[1] / 1e6:.0f} MB RSS summed (before "
        f"{baseline_mb:.0f} MB PSS); load {load_before:.1f}"
    )
    (Path(stack.out) / "hostile.json").write_text(
        json.dumps(
            {"report": report, "refused": {f"{s}<-{k}": v for (s, k), v in table.items()},
             "rms_mm": rms_mm, "quiet_rms_mm": quiet_rms_mm, "quiet_max_mm": quiet_max_mm,
             "cpu_percent_quiet_flood": cpu_pct, "load_average_1min": load_before, "max_mm": max_mm,
             "peak_mb": peak[0] / 1e6, "peak_rss_sum_mb": peak[1] / 1e6,
             "baseline_mb": baseline_mb,
             "refuse_events": sum(announced.values()), "most_events": most_events,
             "stops": len(stops), "contacts": len(contacts)},
            indent=2,
        )
    )  # fmt: skip
    assert row.survived, row.note
    assert not contacts and not stops, f"{len(contacts)} contacts, {len(stops)} stops"
    assert rms_mm <= 1.0 and max_mm <= 3.0, row.note
    assert peak[0] < 2e9, row.note
    assert not missing, f"refusals not counted (service, key, kind, got, sent): {missing}"
    assert not unannounced, f"refusals without a safety event: {unannounced}"
    assert most_events <= FLOOD_S / QUIET_S + 1, f"refusals announced per message: {most_events}"
