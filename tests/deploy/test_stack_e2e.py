"""The whole default stack under ``tmsbot up``: a SIGKILLed service comes back, nothing is left.

``tmsbot up`` runs the secured bus by default: the test watches the heartbeats as the observer,
with the password the first start made in the (test's own) state folder.

Every service module of the stack must import: a broken one fails here (quickly, in
``test_every_service_of_the_stack_loads``, and again before the stack starts), never a skip.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import psutil
import pytest
import zenoh

from tmsbot.schemas.system import Health
from tmsbot.services.bus_config import BusSettings, zenoh_config
from tmsbot.services.security.lab import read_passwords
from tmsbot.services.supervisor.config import default_stack_file
from tmsbot.services.supervisor.stack import load_stack

from support import free_port, wait_until


def _missing_services() -> list[str]:
    """``name (error)`` of every heartbeating stack process whose service does not load."""
    from tmsbot.services.service import load_service

    missing = []
    for proc in load_stack(default_stack_file()).process:
        if proc.heartbeat is None:
            continue
        try:
            load_service(proc.heartbeat)
        except Exception as error:  # noqa: BLE001 - any import failure is a broken module
            missing.append(f"{proc.heartbeat} ({type(error).__name__}: {error})")
    return missing


def test_every_service_of_the_stack_loads():
    missing = _missing_services()
    assert not missing, "stack service modules that do not load: " + "; ".join(missing)


@pytest.mark.e2e
@pytest.mark.slow
def test_full_stack_restarts_a_killed_service_and_leaves_no_process(processes, tmp_path):
    missing = _missing_services()
    assert not missing, "stack service modules that do not load: " + "; ".join(missing)
    port = free_port()
    stack_file = tmp_path / "stack.toml"
    stack_file.write_text(default_stack_file().read_text().replace("7447", str(port)))
    stack = load_stack(stack_file)
    services = [p.heartbeat.replace("-", "_") for p in stack.process if p.heartbeat]

    up = processes.start(
        [
            sys.executable,
            "-m",
            "tmsbot.services.supervisor.cli",
            "up",
            "--stack",
            str(stack_file),
            "--log-dir",
            str(tmp_path / "logs"),
            "--plain",
        ],
        cwd=tmp_path,
        env={"TMSBOT_STATE_DIR": str(tmp_path / "state")},
    )
    beats: dict[str, Health] = {}
    lock = threading.Lock()

    def on_health(sample) -> None:
        health = Health.from_json(sample.payload.to_bytes())
        with lock:
            beats[str(sample.key_expr).split("/")[2]] = (health, time.monotonic())

    session = None
    try:
        assert wait_until(lambda: up.poll() is None and _port_open(port), 30), "no router"
        users = tmp_path / "state" / "secrets" / "users.txt"
        settings = BusSettings(
            mode="client",
            connect=[f"tcp/127.0.0.1:{port}"],
            listen=[],
            multicast_scouting=False,
            user="observer",
            password=read_passwords(users)["observer"],
        )
        session = zenoh.open(zenoh_config(settings))
        session.declare_subscriber("tmsbot/bench/*/health", on_health)

        def all_fresh(after: float) -> bool:
            with lock:
                return all(s in beats and beats[s][1] > after for s in services)

        assert wait_until(lambda: all_fresh(0.0), 120, 0.5), f"heartbeats: {sorted(beats)}"
        with lock:
            victim_pid = beats["ik_solver"][0].pid
        os.kill(victim_pid, signal.SIGKILL)
        killed_at = time.monotonic()

        def restarted() -> bool:
            with lock:
                health, seen = beats["ik_solver"]
            return seen > killed_at and health.pid != victim_pid

        assert wait_until(restarted, 30, 0.2), "ik-solver did not come back"
        back_at = time.monotonic()
        assert wait_until(lambda: all_fresh(back_at), 10, 0.2), "heartbeats did not resume"

        tree = psutil.Process(up.pid).children(recursive=True)
        groups = {os.getpgid(p.pid) for p in tree if p.is_running()}
        assert len(groups) >= len(stack.process)  # one group per process
        os.kill(up.pid, signal.SIGTERM)
        out, _ = up.communicate(timeout=30)
    finally:
        if session is not None:
            session.close()
    text = out.decode()
    assert "event=stack_stopped" in text, text[-2000:]
    assert wait_until(lambda: not _alive([p.pid for p in tree]), 5)
    left = [p.pid for p in psutil.process_iter() if _pgid(p.pid) in groups]
    assert _alive(left) == []
    peak = [ln for ln in text.splitlines() if ln.startswith("event=stack_stopped")][-1]
    print(peak)  # peak_rss_mb of the whole stack (target < 2 GB)


def _port_open(port: int) -> bool:
    import socket

    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _pgid(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except OSError:
        return None


def _alive(pids: list[int]) -> list[int]:
    alive = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                alive.append(pid)
        except psutil.NoSuchProcess:
            pass
    return alive
