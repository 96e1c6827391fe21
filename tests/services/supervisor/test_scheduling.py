"""Scheduling of stack processes (services/supervisor/scheduling.py) on real child processes."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tmsbot.services.supervisor import scheduling
from tmsbot.services.supervisor.stack import StackError, parse_stack


def _realtime_allowed() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))
    except (OSError, PermissionError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


@pytest.fixture
def child():
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()


def test_nice_is_applied_and_described(child):
    applied = scheduling.apply(child.pid, "other", 0, 7)
    assert applied.refused == ()
    assert scheduling.describe(child.pid) == "nice:7" == applied.wanted


@pytest.mark.privileged
@pytest.mark.skipif(not _realtime_allowed(), reason="needs root or CAP_SYS_NICE")
@pytest.mark.parametrize("sched", ["fifo", "rr"])
def test_realtime_class_is_applied_and_threads_started_later_inherit_it(sched):
    code = (
        "import os, sys, threading, time\n"
        "sys.stdin.readline()\n"  # wait until the parent has set the class
        "out = []\n"
        "t = threading.Thread(target=lambda: out.append(os.sched_getscheduler(0)))\n"
        "t.start(); t.join(); print(out[0], flush=True)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        applied = scheduling.apply(proc.pid, sched, 20, -5, cpus=[0])
        assert applied.refused == ()
        assert scheduling.describe(proc.pid) == f"{sched}:20"
        assert os.sched_getaffinity(proc.pid) == {0}
        out, _ = proc.communicate("go\n", timeout=10)
        assert int(out) == scheduling.POLICIES[sched]
    finally:
        proc.kill()
        proc.wait()


def test_a_refusal_is_returned_not_raised(child):
    applied = scheduling.apply(child.pid, "other", 0, 0, cpus=[4096])  # no such CPU
    assert len(applied.refused) == 1 and "cpus [4096]" in applied.refused[0]
    assert scheduling.describe(child.pid) == "nice:0"


def test_describe_a_process_that_is_gone():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    assert scheduling.describe(proc.pid) == "?"


@pytest.mark.parametrize(
    "fields, message",
    [
        ('sched = "fifo"', "sched fifo needs rt_priority 1-99, got 0"),
        ("rt_priority = 10", "rt_priority is for sched fifo or rr"),
        ('sched = "idle"', "sched"),
    ],
)
def test_stack_rejects_inconsistent_scheduling(fields, message):
    text = f'[[process]]\nname = "a"\ncommand = "tmsbot run ik-solver"\n{fields}\n'
    with pytest.raises(StackError, match=message):
        parse_stack(text)
