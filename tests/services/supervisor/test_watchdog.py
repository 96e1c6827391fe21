"""The supervisor's heartbeat watchdog on real processes: a router and an ik-solver on loopback.

A service that stops sending heartbeats (here: SIGSTOP, as a hung process or one whose bus
session never rejoined) is killed after ``watchdog_s`` and restarted by its policy; one that
has not been heard from yet (starting up) is left alone.
"""

from __future__ import annotations

import os
import signal
import threading

from tmsbot.services.supervisor.stack import parse_stack
from tmsbot.services.supervisor.supervise import Supervisor

from support import free_port, wait_until


def _stack(port: int, watchdog_s: float) -> str:
    return f"""
[stack]
rig = "watchdog"
stop_timeout_s = 3.0

[stack.env]
TMSBOT_BUS_RIG = "watchdog"
TMSBOT_BUS_CONNECT = '["tcp/127.0.0.1:{port}"]'
TMSBOT_BUS_MULTICAST_SCOUTING = "false"

[[process]]
name = "router"
command = "tmsbot router -l tcp/127.0.0.1:{port}"
ready_tcp = "127.0.0.1:{port}"

[[process]]
name = "ik-solver"
command = "tmsbot run ik-solver"
depends_on = ["router"]
watchdog_s = {watchdog_s}
restart = {{ policy = "always", backoff_initial_s = 0.2 }}
"""


def test_a_silent_service_is_killed_and_restarted(tmp_path):
    stack = parse_stack(_stack(free_port(), watchdog_s=3.0))
    out = (tmp_path / "supervisor.log").open("w")
    supervisor = Supervisor(stack, log_dir=tmp_path / "logs", out=out, tty=False)
    thread = threading.Thread(target=supervisor.run, daemon=True)
    thread.start()
    ik = supervisor.table["ik-solver"]
    try:

        def heard(pid: int) -> bool:
            beat = supervisor.monitor.latest("ik-solver") if supervisor.monitor else None
            return beat is not None and beat.health.pid == pid

        assert wait_until(lambda: ik.pid is not None and heard(ik.pid), 40), ik.last_error
        first = ik.pid
        os.kill(first, signal.SIGSTOP)  # no heartbeat from here on
        assert wait_until(lambda: ik.watchdog_kills == 1, 15)
        assert wait_until(lambda: ik.pid not in (None, first) and heard(ik.pid), 40)
        assert ik.restarts == 1 and ik.watchdog_kills == 1
    finally:
        supervisor.request_stop()
        thread.join(20)
        out.close()
    assert not thread.is_alive()
