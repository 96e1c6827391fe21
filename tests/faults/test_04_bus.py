"""Bus faults: the router killed and restarted, a service's session dropped (SIGSTOP > lease)."""

from __future__ import annotations

import signal

import pytest
from fault_stack import MAX_JUMP_MM, now_ns, pause

pytestmark = [pytest.mark.faults, pytest.mark.slow]


def test_router_sigkill_services_reconnect(stack, record):
    row, t0 = stack.begin("SIGKILL router")
    old = stack.pid("router")
    stack.kill_group(old, signal.SIGKILL)
    stack.wait_restarted("router", old)
    row = record(stack.finish(row, t0, now_ns(), recover_timeout_s=45))
    assert row.survived, row.note
    assert row.coil_jump_mm < MAX_JUMP_MM and not stack.contacts(t0)


def test_service_session_dropped_by_sigstop_longer_than_lease(stack, record):
    row, t0 = stack.begin("ik-solver SIGSTOP 12 s (> lease)")
    pid = stack.pid("ik-solver")
    pause(pid, 12.0)
    row = stack.finish(row, t0, now_ns(), recover_timeout_s=30)
    ik = stack.supervisor.table["ik-solver"]
    if stack.pid("ik-solver") != pid:
        # Its session did not rejoin (zenoh issue #2806, open upstream; seen once, in a
        # clean-clone CI run, 2026-12-16): the supervisor's heartbeat watchdog killed and
        # restarted it. The stack survives either way; the row says which.
        assert ik.watchdog_kills >= 1, "the ik-solver was replaced, and not by the watchdog"
        row.note = (row.note + " session did not rejoin: restarted by the watchdog").strip()
    record(row)
    assert row.survived, row.note
    assert row.coil_jump_mm < MAX_JUMP_MM and not stack.contacts(t0)
