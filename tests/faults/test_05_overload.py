"""Overload: one core kept busy by another process for 10 s: no crash, no safety rule broken."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from rig import MAX_JUMP_MM, now_ns

pytestmark = [pytest.mark.faults, pytest.mark.slow]


def test_one_core_busy_for_ten_seconds(rig, record):
    row, t0 = rig.begin("one core busy 10 s")
    goals_before = len(rig.watch.since("goals", t0 - 5_000_000_000, t0)) / 5.0
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(10.0)
    finally:
        hog.kill()
        hog.wait(timeout=5)
    t_end = now_ns()
    goals_during = len(rig.watch.since("goals", t0, t_end)) / ((t_end - t0) / 1e9)
    errors = [e for *_, e, _ in rig.watch.since("truth", t0, t_end) if e is not None]
    row = record(rig.finish(row, t0, t_end))
    row.note = (f"goals {goals_before:.0f}/s -> {goals_during:.0f}/s, coil error max "
                f"{max(errors):.2f} mm")  # fmt: skip
    assert hog.poll() is not None
    assert row.survived, row.note
    assert row.coil_jump_mm < MAX_JUMP_MM
    assert not rig.contacts(t0)
    clearance = rig.min_clearance_mm(t0, t_end)
    assert clearance is None or clearance > 0
