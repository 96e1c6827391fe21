"""Restart back-off and clean stop of the supervisor (services/supervisor/supervise.py).

Stand-in commands (``python -c`` loops) replace services so the logic is tested without a bus.
"""

from __future__ import annotations

import io
import json
import os
import signal
import sys
import textwrap
import time

import psutil
import pytest

from tmsbot.services.supervisor.stack import parse_stack
from tmsbot.services.supervisor.supervise import Supervisor

from support import wait_until

PY = sys.executable


def _stack(*processes: str, stop_timeout_s: float = 2.0):
    return parse_stack(f"[stack]\nstop_timeout_s = {stop_timeout_s}\n" + "\n".join(processes))


def _process(name: str, code: str, restart: str = "", **extra: str) -> str:
    lines = [
        "[[process]]",
        f"name = {json.dumps(name)}",
        f"command = {json.dumps([PY, '-c', textwrap.dedent(code)])}",
    ]
    if restart:
        lines.append(f"restart = {{ {restart} }}")
    lines += [f"{k} = {v}" for k, v in extra.items()]
    return "\n".join(lines) + "\n"


def _run(supervisor: Supervisor, until, timeout_s: float = 20.0) -> int:
    deadline = time.monotonic() + timeout_s

    def tick(sup: Supervisor) -> None:
        if until(sup) or time.monotonic() > deadline:
            sup.request_stop()

    supervisor.on_tick = tick
    return supervisor.run()


CRASH = "import sys, time; time.sleep(0.05); sys.exit(3)"


def test_crashing_process_is_restarted_with_growing_backoff_until_max_restarts(tmp_path):
    stack = _stack(
        _process(
            "crasher",
            CRASH,
            'policy = "on-failure", backoff_initial_s = 0.05, backoff_max_s = 0.3, '
            "max_restarts = 4, window_s = 60",
        )
    )
    out = io.StringIO()
    sup = Supervisor(stack, log_dir=tmp_path, out=out, tty=False, monitor=False)
    code = _run(sup, lambda s: s.table["crasher"].state == "failed")
    m = sup.table["crasher"]
    assert code == 1
    assert m.state == "failed"
    assert m.restarts == 4
    assert m.delays_s == [0.05, 0.1, 0.2, 0.3]
    assert len(set(m.pids)) == 5  # first start + 4 restarts, each a new process
    assert m.last_exit == 3
    assert "state=failed" in out.getvalue()


def test_restarts_outside_the_window_do_not_count(tmp_path):
    # A window shorter than the back-off: every crash is the first of its window.
    stack = _stack(
        _process(
            "crasher",
            CRASH,
            'policy = "always", backoff_initial_s = 0.05, backoff_max_s = 1, '
            "max_restarts = 1, window_s = 0.01",
        )
    )
    sup = Supervisor(stack, log_dir=tmp_path, out=io.StringIO(), tty=False, monitor=False)
    _run(sup, lambda s: s.table["crasher"].restarts >= 3)
    m = sup.table["crasher"]
    assert m.restarts >= 3
    assert set(m.delays_s) == {0.05}
    assert m.state != "failed"


@pytest.mark.parametrize(
    ("policy", "exit_code", "state", "restarted"),
    [
        ("never", 3, "failed", False),
        ("never", 0, "exited", False),
        ("on-failure", 0, "exited", False),
        ("always", 0, None, True),
    ],
)
def test_restart_policies(tmp_path, policy, exit_code, state, restarted):
    code = f"import sys, time; time.sleep(0.05); sys.exit({exit_code})"
    stack = _stack(_process("p", code, f'policy = "{policy}", backoff_initial_s = 0.05'))
    sup = Supervisor(stack, log_dir=tmp_path, out=io.StringIO(), tty=False, monitor=False)
    _run(sup, lambda s: s.table["p"].restarts >= 1 or s.table["p"].state in ("failed", "exited"))
    m = sup.table["p"]
    assert (m.restarts >= 1) is restarted
    if state is not None:
        assert m.state == state


def test_crash_output_becomes_the_last_error(tmp_path):
    code = "import sys; print('boom: no camera', flush=True); sys.exit(2)"
    stack = _stack(_process("p", code, 'policy = "never"'))
    sup = Supervisor(stack, log_dir=tmp_path, out=io.StringIO(), tty=False, monitor=False)
    _run(sup, lambda s: s.table["p"].state == "failed")
    assert sup.table["p"].last_error == "exit 2: boom: no camera"
    assert (tmp_path / "p.log").read_text().strip() == "boom: no camera"


def test_a_process_env_overrides_the_stack_env(tmp_path):
    code = "import os, sys; print(os.environ['TMSBOT_X'], os.environ['TMSBOT_Y'], flush=True)"
    stack = parse_stack(
        '[stack]\nstop_timeout_s = 2.0\n[stack.env]\nTMSBOT_X = "stack"\nTMSBOT_Y = "stack"\n'
        + _process("p", code, 'policy = "never"', env='{ TMSBOT_X = "process" }')
    )
    sup = Supervisor(stack, log_dir=tmp_path, out=io.StringIO(), tty=False, monitor=False)
    _run(sup, lambda s: s.table["p"].state in ("exited", "failed"))
    assert (tmp_path / "p.log").read_text().split() == ["process", "stack"]


def test_dependant_waits_for_ready_tcp(tmp_path):
    from support import free_port

    port = free_port()
    server = f"""
        import socket, time
        time.sleep(0.5)
        s = socket.socket(); s.bind(("127.0.0.1", {port})); s.listen()
        while True: time.sleep(1)
    """
    stack = _stack(
        _process("server", server, ready_tcp=json.dumps(f"127.0.0.1:{port}")),
        _process("client", "import time; time.sleep(30)", depends_on='["server"]'),
    )
    sup = Supervisor(stack, log_dir=tmp_path, out=io.StringIO(), tty=False, monitor=False)
    seen: list[tuple[str, str]] = []

    def until(s: Supervisor) -> bool:
        seen.append((s.table["server"].state, s.table["client"].state))
        return s.table["client"].state == "up"

    _run(sup, until)
    assert ("up", "waiting") in seen  # the server ran before it listened; the client waited
    assert seen[-1] == ("up", "up")


# A stand-in service: forks a grandchild into its own group, ignores SIGTERM if asked, and
# writes its pid and the grandchild's to a file.
STUBBORN = """
    import os, signal, subprocess, sys, time
    if {ignore_term}:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"])
    with open({path!r}, "w") as f:
        f.write(f"{{os.getpid()}} {{child.pid}}")
    while True:
        time.sleep(0.1)
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_everything_and_leaves_no_process(tmp_path, processes, sig):
    pidfiles = {name: tmp_path / f"{name}.pids" for name in ("polite", "stubborn")}
    stack_file = tmp_path / "stack.toml"
    stack_file.write_text(
        "[stack]\nstop_timeout_s = 1.0\n"
        + _process("polite", STUBBORN.format(ignore_term=False, path=str(pidfiles["polite"])))
        + _process("stubborn", STUBBORN.format(ignore_term=True, path=str(pidfiles["stubborn"])))
    )
    up = processes.start(
        [
            PY,
            "-m",
            "tmsbot.services.supervisor.cli",
            "up",
            "--stack",
            str(stack_file),
            "--log-dir",
            str(tmp_path / "logs"),
        ],
    )
    assert wait_until(lambda: all(p.exists() and p.read_text() for p in pidfiles.values()), 20)
    pids = [int(x) for p in pidfiles.values() for x in p.read_text().split()]
    groups = {int(p.read_text().split()[0]) for p in pidfiles.values()}
    supervisor = psutil.Process(up.pid)
    children = supervisor.children(recursive=True)
    assert {c.pid for c in children} >= set(pids)
    assert all(os.getpgid(pid) in groups for pid in pids)  # own group per process, not ours
    assert all(os.getpgid(pid) != os.getpgid(up.pid) for pid in pids)

    os.kill(up.pid, sig)
    out, _ = up.communicate(timeout=20)
    text = out.decode()
    assert up.returncode == 0, text
    assert "event=stack_stopped" in text

    def gone(pid: int) -> bool:
        try:
            return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return True

    assert wait_until(lambda: all(gone(pid) for pid in pids), 5)
    left = [p.pid for p in psutil.process_iter() if _pgid(p.pid) in groups and not gone(p.pid)]
    assert left == []


def _pgid(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except OSError:
        return None


def test_the_stack_memory_is_sampled_as_pss_shared_pages_once(tmp_path):
    """Two processes that share numpy's pages: their PSS sum stays below their RSS sum (the
    RSS of each counts the shared libraries again), and the supervisor's peak holds it."""
    from tmsbot.services.supervisor.status import tree_pss_bytes, tree_rss_bytes

    code = """
        import numpy, time
        block = numpy.ones(20_000_000 // 8)  # 20 MB of its own
        print("ready", flush=True)
        time.sleep(60)
    """
    stack = _stack(_process("a", code), _process("b", code))
    supervisor = Supervisor(stack, out=io.StringIO(), tty=False, monitor=False, pss_period_s=0.2)
    seen: dict[str, int] = {}

    def measured(sup: Supervisor) -> bool:
        pids = [m.pid for m in sup.order]
        if None in pids or time.monotonic() - sup.order[0].started_s < 3.0:
            return False
        seen["pss"] = sum(tree_pss_bytes(pid) for pid in pids)
        seen["rss"] = sum(tree_rss_bytes(pid) for pid in pids)
        sup.sample_pss()
        return True

    _run(supervisor, measured, timeout_s=30)
    assert seen["pss"] > 40e6, seen  # both blocks, at least
    assert seen["pss"] < seen["rss"] - 10e6, seen  # numpy's shared pages counted once
    assert supervisor.peak_total_pss >= seen["pss"]


# Ignores SIGTERM for ``linger_s``, then writes ``done`` and exits: a recorder finishing its queue.
LINGERING = """
    import signal, sys, time
    def finish(*_):
        time.sleep({linger_s})
        open({path!r}, "w").write("done")
        sys.exit(0)
    signal.signal(signal.SIGTERM, finish)
    while True:
        time.sleep(0.05)
"""


def test_a_process_own_stop_timeout_outlasts_the_stack_one(tmp_path, caplog):
    """The stack's 0.5 s would kill both; the writer's own 10 s lets it finish (1.5 s after its
    SIGTERM), and the one without its own is killed at the stack's."""
    done = {name: tmp_path / f"{name}.done" for name in ("writer", "plain")}
    stack = _stack(
        _process(
            "writer",
            LINGERING.format(linger_s=1.5, path=str(done["writer"])),
            stop_timeout_s="10.0",
        ),
        _process("plain", LINGERING.format(linger_s=1.5, path=str(done["plain"]))),
        stop_timeout_s=0.5,
    )
    assert [p.stop_timeout_s for p in stack.process] == [10.0, None]
    supervisor = Supervisor(stack, log_dir=tmp_path, out=io.StringIO(), tty=False, monitor=False)
    started = time.monotonic()
    with caplog.at_level("WARNING", logger="tmsbot.supervisor"):
        _run(supervisor, lambda sup: all(m.state == "up" for m in sup.order) and _settled(started))
    assert done["writer"].read_text() == "done"
    assert not done["plain"].exists()
    killed = [r.getMessage() for r in caplog.records if "event=process_kill" in r.getMessage()]
    assert len(killed) == 1 and "process=plain" in killed[0], killed


def _settled(started: float) -> bool:
    """Both stand-ins have had time to install their SIGTERM handler."""
    return time.monotonic() - started > 1.0


# Listens on a port and counts the connections it accepts, into a file: a router's port.
COUNTING_LISTENER = """
    import socket
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", {port}))
    server.listen(64)
    n = 0
    while True:
        conn, _ = server.accept()
        conn.close()
        n += 1
        open({path!r}, "w").write(str(n))
"""


def test_a_ready_port_is_probed_once_while_dependants_wait(tmp_path):
    """A dependant waiting 2 s for another dependency does not probe the router's port on
    every tick (a TLS router took each probe as a failed handshake and throttled new
    sessions): one accepted probe marks that pid ready."""
    from support import free_port

    port, count = free_port(), tmp_path / "accepted"
    stack = _stack(
        _process(
            "router",
            COUNTING_LISTENER.format(port=port, path=str(count)),
            ready_tcp=json.dumps(f"127.0.0.1:{port}"),
        ),
        _process(
            "never",
            "import time; time.sleep(60)",
            ready_tcp=json.dumps(f"127.0.0.1:{free_port()}"),
            ready_timeout_s="2.0",
        ),
        _process("dependant", "import time; time.sleep(60)", depends_on='["router", "never"]'),
    )
    sup = Supervisor(stack, log_dir=tmp_path, out=io.StringIO(), tty=False, monitor=False)
    _run(sup, lambda s: s.table["dependant"].state == "up", timeout_s=20)
    assert sup.table["dependant"].pids, "the dependant never started"
    assert wait_until(lambda: count.exists(), 5)
    assert int(count.read_text()) == 1, count.read_text()
