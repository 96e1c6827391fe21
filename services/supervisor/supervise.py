"""Process management: each stack process in its own process group, restarted with back-off.

:class:`Supervisor` starts processes in dependency order, polls them, restarts one that ended
according to its :class:`~tmsbot.services.supervisor.stack.RestartPolicy`, and on stop sends
SIGTERM to every process group, then SIGKILL to each group still alive after its stop timeout
(the process's own ``stop_timeout_s``, else the stack's), so nothing it started outlives it
(short of a SIGKILL of the supervisor itself: run it under systemd, or use the units in
deploy/systemd, where that matters).
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import psutil

from tmsbot.services.supervisor import scheduling
from tmsbot.services.supervisor.stack import ProcessSpec, Stack
from tmsbot.services.supervisor.status import HeartbeatMonitor, Row, render_table, status_line
from tmsbot.services.supervisor.status import tree_pss_bytes as _tree_pss
from tmsbot.services.supervisor.status import tree_rss_bytes as _tree_rss

log = logging.getLogger("tmsbot.supervisor")

TICK_S = 0.05


@dataclass
class Managed:
    """Runtime state of one stack process."""

    spec: ProcessSpec
    state: str = "waiting"  # waiting, up, backoff, exited, failed, stopped
    proc: subprocess.Popen | None = None
    restarts: int = 0
    #: monotonic times of the restarts scheduled within the policy's window
    recent: collections.deque = field(default_factory=collections.deque)
    next_start_s: float = 0.0
    started_s: float = 0.0
    waiting_since_s: float = 0.0
    last_exit: int | None = None
    last_error: str = ""
    delays_s: list[float] = field(default_factory=list)
    pids: list[int] = field(default_factory=list)
    #: The pid whose ``ready_tcp`` port once accepted: not probed again while it lives.
    tcp_ready_pid: int | None = None
    #: Kills by the heartbeat watchdog (:attr:`ProcessSpec.watchdog_s`).
    watchdog_kills: int = 0

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None and self.proc.poll() is None else None


def _tcp_ready(host_port: str) -> bool:
    host, _, port = host_port.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=0.2):
            return True
    except OSError:
        return False


def _tail(path: Path | None, limit: int = 4096) -> str:
    """What a crashed process said last: its last error line, else its last line."""
    if path is None or not path.exists():
        return ""
    with path.open("rb") as f:
        f.seek(max(0, path.stat().st_size - limit))
        lines = [ln.strip() for ln in f.read().decode(errors="replace").splitlines()]
    lines = [ln for ln in lines if ln]
    errors = [ln for ln in lines if any(w in ln for w in ("ERROR", "Error", "error", "Traceback"))]
    return (errors or lines or [""])[-1][:300]


def bus_settings_for(stack: Stack):
    """The supervisor's own bus settings: the stack's TMSBOT_BUS_* env over the process env."""
    from tmsbot.services.bus import BusSettings

    overrides: dict[str, object] = {"rig": stack.stack.rig, "listen": []}
    for name in BusSettings.model_fields:
        value = stack.stack.env.get(f"TMSBOT_BUS_{name.upper()}")
        if value is not None:
            try:
                overrides[name] = json.loads(value)
            except json.JSONDecodeError:
                overrides[name] = value
    if overrides.get("mode", "peer") == "router":
        overrides["mode"] = "peer"
    return BusSettings(**overrides)


class Supervisor:
    """Runs a stack until :meth:`request_stop`, a signal, or a duration ends."""

    def __init__(
        self,
        stack: Stack,
        only: list[str] | None = None,
        log_dir: Path | None = None,
        out: TextIO | None = None,
        tty: bool | None = None,
        monitor: HeartbeatMonitor | None | bool = True,
        status_period_s: float = 1.0,
        heartbeat_timeout_s: float = 3.0,
        rss_target_bytes: int = 2 * 1024**3,
        pss_period_s: float = 5.0,
    ) -> None:
        self.stack = stack
        self.order = [Managed(spec) for spec in stack.start_order(only)]
        self.table = {m.spec.name: m for m in self.order}
        self.log_dir = log_dir
        self.out = out or sys.stdout
        self.tty = self.out.isatty() if tty is None else tty
        self.status_period_s = status_period_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.rss_target_bytes = rss_target_bytes
        self._stop = threading.Event()
        self._stopping = False
        self._shown: dict[str, tuple] = {}
        self.peak_total_rss = 0
        self.last_total_rss = 0
        #: The stack's memory as PSS (shared pages once): what the memory target judges.
        #: Sampled every ``pss_period_s`` (reading smaps costs ~10 ms a process), and at stop.
        self.pss_period_s = pss_period_s
        self.peak_total_pss = 0
        self.last_total_pss = 0
        #: Every PSS sample: (seconds since the supervisor was made, {process: bytes}), the
        #: supervisor itself as ``supervisor``.
        self.pss_samples: list[tuple[float, dict[str, int]]] = []
        self._created = time.monotonic()
        self._next_pss = 0.0
        self.on_tick: Callable[[Supervisor], None] | None = None
        if monitor is True:
            wants = any(m.spec.heartbeat for m in self.order)
            monitor = HeartbeatMonitor(bus_settings_for(stack), stack.stack.rig) if wants else None
        self.monitor: HeartbeatMonitor | None = monitor or None

    # -- control -------------------------------------------------------------------------
    def request_stop(self, *_: object) -> None:
        """Ask the run loop to stop everything (signal-safe)."""
        self._stop.set()

    def run(self, duration_s: float | None = None) -> int:
        """Start the stack and supervise it; returns 0, or 1 if a process ended failed."""
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, self.request_stop)
        if self.monitor is not None:
            # Opening may wait for the router: never block the loop on it.
            threading.Thread(target=self._open_monitor, daemon=True).start()
        started = time.monotonic()
        next_status = started
        try:
            for m in self.order:
                m.waiting_since_s = started
            while not self._stop.is_set():
                now = time.monotonic()
                if duration_s is not None and now - started >= duration_s:
                    break
                self._step(now)
                if now >= next_status:
                    self._show(now - started)
                    next_status = now + self.status_period_s
                if self.on_tick is not None:
                    self.on_tick(self)
                self._stop.wait(TICK_S)
        finally:
            self.stop_all()
            self._show(time.monotonic() - started, final=True)
            if self.monitor is not None:
                self.monitor.close()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return 1 if any(m.state == "failed" for m in self.order) else 0

    def _open_monitor(self) -> None:
        try:
            self.monitor.open()
        except Exception as error:  # noqa: BLE001 - status without heartbeats still works
            log.warning("event=monitor_failed error=%r", error)

    # -- one tick ------------------------------------------------------------------------
    def _step(self, now: float) -> None:
        for m in self.order:
            if m.state == "waiting" and self._deps_ready(m, now):
                self._start(m, now)
            elif m.state == "backoff" and now >= m.next_start_s:
                m.restarts += 1
                self._start(m, now)
            elif m.state == "up" and m.proc is not None and m.proc.poll() is not None:
                self._ended(m, now)
            elif m.state == "up" and m.proc is not None:
                self._watchdog(m, now)

    def _watchdog(self, m: Managed, now: float) -> None:
        """Kill a running process whose heartbeat was heard and has been silent for
        ``watchdog_s``; the next tick sees it ended and restarts it by its policy."""
        if m.spec.watchdog_s is None or m.spec.heartbeat is None or self.monitor is None:
            return
        beat = self.monitor.latest(m.spec.heartbeat)
        if beat is None or beat.health.pid != m.proc.pid:
            return  # not heard from this process yet: starting up (ready_timeout_s applies)
        silent_s = now - beat.recv_s
        if silent_s > m.spec.watchdog_s:
            m.watchdog_kills += 1
            log.warning(
                "event=watchdog process=%s pid=%d no_heartbeat_s=%.1f action=kill",
                m.spec.name, m.proc.pid, silent_s,
            )  # fmt: skip
            _kill_group(m.proc.pid, signal.SIGKILL)

    def _ready(self, m: Managed) -> bool:
        if m.state != "up" or m.proc is None or m.proc.poll() is not None:
            return False
        if m.spec.ready_tcp is not None:
            # Once per pid: every probe is a TCP connection that never speaks, and a TLS
            # router counts each as a failed handshake and pauses its accept loop 100 ms
            # (eclipse-zenoh/zenoh#2685, open upstream). Probed on every tick for every
            # waiting dependant, no new TLS session got in until they stopped (the TLS
            # demo's services timed out twice, 30 s each).
            if m.tcp_ready_pid == m.proc.pid:
                return True
            if _tcp_ready(m.spec.ready_tcp):
                m.tcp_ready_pid = m.proc.pid
                return True
            return False
        if m.spec.heartbeat is not None and self.monitor is not None:
            beat = self.monitor.latest(m.spec.heartbeat)
            return beat is not None and beat.health.pid == m.proc.pid
        return True

    def _deps_ready(self, m: Managed, now: float) -> bool:
        pending = [
            d for d in m.spec.depends_on if d in self.table and not self._ready(self.table[d])
        ]
        if not pending:
            return True
        slowest = max(self.table[d].spec.ready_timeout_s for d in pending)
        if now - m.waiting_since_s > slowest:
            log.warning("event=start_anyway process=%s not_ready=%s", m.spec.name, pending)
            return True
        return False

    def _start(self, m: Managed, now: float) -> None:
        # A process's own env overrides the stack's, which overrides the supervisor's.
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **self.stack.stack.env, **m.spec.env}
        output: int | object = subprocess.DEVNULL
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            output = (self.log_dir / f"{m.spec.name}.log").open("ab")
        try:
            m.proc = subprocess.Popen(
                m.spec.argv(),
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=output,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # own session, own process group (pgid == pid)
            )
        except OSError as error:
            m.proc = None
            m.last_error = f"cannot start: {error}"
            self._ended(m, now, code=127)
            return
        finally:
            if output is not subprocess.DEVNULL:
                output.close()
        # Set from here, before the child starts its threads (they inherit): a preexec_fn is
        # unsafe in a process that runs zenoh's threads.
        applied = scheduling.apply(
            m.proc.pid, m.spec.sched, m.spec.rt_priority, m.spec.nice, m.spec.cpus
        )
        if applied.refused:
            log.warning("event=sched_refused process=%s wanted=%s refused=%s", m.spec.name,
                        applied.wanted, json.dumps("; ".join(applied.refused)))  # fmt: skip
        m.state, m.started_s = "up", now
        m.pids.append(m.proc.pid)
        log.info("event=process_start process=%s pid=%d", m.spec.name, m.proc.pid)

    def _log_path(self, m: Managed) -> Path | None:
        return None if self.log_dir is None else self.log_dir / f"{m.spec.name}.log"

    def _ended(self, m: Managed, now: float, code: int | None = None) -> None:
        if m.proc is not None:
            code = m.proc.returncode
            _kill_group(m.proc.pid, signal.SIGKILL)  # whatever the process left in its group
        m.last_exit = code
        said = _tail(self._log_path(m))
        how = f"signal {-code}" if code is not None and code < 0 else f"exit {code}"
        m.last_error = f"{how}: {said}" if said else how
        policy = m.spec.restart
        if self._stopping:
            m.state = "stopped"
            return
        if policy.policy == "never" or (policy.policy == "on-failure" and code == 0):
            m.state = "exited" if code == 0 else "failed"
            log.info("event=process_end process=%s %s restart=no", m.spec.name, how)
            return
        while m.recent and now - m.recent[0] > policy.window_s:
            m.recent.popleft()
        if len(m.recent) >= policy.max_restarts:
            m.state = "failed"
            log.error(
                "event=process_failed process=%s %s restarts_in_window=%d max=%d",
                m.spec.name,
                how,
                len(m.recent),
                policy.max_restarts,
            )
            return
        m.recent.append(now)
        delay = policy.delay_s(len(m.recent))
        m.delays_s.append(delay)
        m.state, m.next_start_s = "backoff", now + delay
        log.warning("event=process_end process=%s %s restart_in_s=%.2f", m.spec.name, how, delay)

    # -- stopping ------------------------------------------------------------------------
    def stop_all(self) -> None:
        """SIGTERM every process group (dependants first), then SIGKILL what is left."""
        self._stopping = True
        live = [m for m in reversed(self.order) if m.proc is not None]
        for m in live:
            if m.proc.poll() is None:
                _kill_group(m.proc.pid, signal.SIGTERM)
        start = time.monotonic()
        default_s = self.stack.stack.stop_timeout_s
        deadline = {id(m): start + (m.spec.stop_timeout_s or default_s) for m in live}
        waiting = [m for m in live if _group_alive(m.proc)]
        while waiting:
            now = time.monotonic()
            for m in [m for m in waiting if now >= deadline[id(m)]]:
                log.warning(
                    "event=process_kill process=%s pid=%d after_s=%.1f",
                    m.spec.name,
                    m.proc.pid,
                    now - start,
                )
                _kill_group(m.proc.pid, signal.SIGKILL)
            waiting = [m for m in waiting if now < deadline[id(m)] and _group_alive(m.proc)]
            if waiting:
                time.sleep(TICK_S)
        for m in live:
            with contextlib.suppress(subprocess.TimeoutExpired):
                m.proc.wait(timeout=2.0)
            if m.state in ("up", "backoff", "waiting"):
                m.state = "stopped"
        for m in self.order:
            if m.state in ("backoff", "waiting"):
                m.state = "stopped"

    # -- status --------------------------------------------------------------------------
    def rows(self) -> list[Row]:
        """Current status of every process (heartbeat figures when the service sends them)."""
        now = time.monotonic()
        rows = []
        for m in self.order:
            pid = m.pid
            row = Row(
                name=m.spec.name,
                state=m.state,
                pid=pid,
                restarts=m.restarts,
                rss_bytes=_tree_rss(pid) if pid else 0,
                last_error=m.last_error,
                sched=scheduling.describe(pid) if pid else "",
                sched_wanted=scheduling.wanted(m.spec.sched, m.spec.rt_priority, m.spec.nice),
            )
            beat = (
                self.monitor.latest(m.spec.heartbeat) if self.monitor and m.spec.heartbeat else None
            )
            if beat is not None and pid is not None and beat.health.pid == pid:
                row.heartbeat_pid = beat.health.pid
                row.heartbeat_age_s = now - beat.recv_s
                row.rate_hz = beat.rate_hz
                row.last_error = beat.health.last_error or m.last_error
                row.detail = beat.health.detail
                if row.heartbeat_age_s > self.heartbeat_timeout_s:
                    row.state = "silent"
                elif beat.health.state == "degraded":
                    row.state = "degraded"
            elif m.state == "up" and m.spec.heartbeat and self.monitor is not None:
                row.state = "starting"
            rows.append(row)
        return rows

    def sample_pss(self) -> int:
        """The stack's PSS now (bytes: this process and every managed process tree); kept as
        ``last_total_pss`` and in ``peak_total_pss``."""
        per = {"supervisor": 0}
        with contextlib.suppress(psutil.Error, AttributeError):
            per["supervisor"] = psutil.Process().memory_full_info().pss
        per |= {m.spec.name: _tree_pss(m.pid) for m in self.order if m.pid}
        total = sum(per.values())
        self.pss_samples.append((time.monotonic() - self._created, per))
        self.last_total_pss = total
        self.peak_total_pss = max(self.peak_total_pss, total)
        return total

    def _show(self, uptime_s: float, final: bool = False) -> None:
        rows = self.rows()
        own = psutil.Process().memory_info().rss
        total = own + sum(r.rss_bytes for r in rows)
        self.last_total_rss = total
        self.peak_total_rss = max(self.peak_total_rss, total)
        if time.monotonic() >= self._next_pss and not final:
            self._next_pss = time.monotonic() + self.pss_period_s
            self.sample_pss()
        if self.tty and not final:
            text = render_table(rows, total, self.rss_target_bytes, uptime_s)
            self.out.write("\x1b[H\x1b[2J" + text + "\n")
        else:
            changed = False
            for row in rows:
                if self._shown.get(row.name) != row.key():
                    self._shown[row.name] = row.key()
                    self.out.write(status_line(row) + "\n")
                    changed = True
            if changed or final:
                self.out.write(
                    f"event={'stack_stopped' if final else 'stack_rss'} "
                    f"total_rss_mb={total / 1e6:.1f} peak_rss_mb={self.peak_total_rss / 1e6:.1f} "
                    f"peak_pss_mb={self.peak_total_pss / 1e6:.1f} "
                    f"target_mb={self.rss_target_bytes / 1e6:.0f}\n"
                )
        self.out.flush()


def _kill_group(pgid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


def _group_alive(proc: subprocess.Popen) -> bool:
    """Whether any process is left in ``proc``'s group (reaping the leader first)."""
    proc.poll()
    try:
        os.killpg(proc.pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # The group may hold only the leader as a zombie not yet reaped by poll(): check psutil.
    try:
        members = [p for p in psutil.process_iter(["pid"]) if _pgid(p.pid) == proc.pid]
    except psutil.Error:
        return True
    return any(_pgid(p.pid) == proc.pid and p.status() != psutil.STATUS_ZOMBIE for p in members)


def _pgid(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except OSError:
        return None
