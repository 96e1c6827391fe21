"""Live status of the stack: the services' heartbeats from the bus, memory from psutil.

A :class:`HeartbeatMonitor` keeps the newest ``Health`` per service (zenoh thread: only a dict
update under a lock). :func:`render_table` and :func:`status_line` turn a snapshot into text.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from dataclasses import dataclass, field

import psutil

from tmsbot.schemas.system import Health

log = logging.getLogger("tmsbot.supervisor")


@dataclass
class Heartbeat:
    """The newest heartbeat of one service, with its publish rate (messages/s, all keys)."""

    health: Health
    recv_s: float
    rate_hz: float = 0.0


class HeartbeatMonitor:
    """Follows ``tmsbot/<rig>/*/health`` on one zenoh session (keyed by the service chunk)."""

    def __init__(self, bus_settings, rig: str) -> None:
        self._settings = bus_settings
        self.key_expr = f"tmsbot/{rig}/*/health"
        self._lock = threading.Lock()
        self._latest: dict[str, Heartbeat] = {}
        self._session = None
        self.invalid = 0

    def open(self) -> HeartbeatMonitor:
        import zenoh

        from tmsbot.services.bus_config import zenoh_config

        self._session = zenoh.open(zenoh_config(self._settings))
        self._session.declare_subscriber(self.key_expr, self._on_sample)
        return self

    def _on_sample(self, sample) -> None:
        chunk = str(sample.key_expr).split("/")[2]
        try:
            health = Health.from_json(sample.payload.to_bytes())
        except Exception:  # noqa: BLE001 - a bad heartbeat is counted, never fatal
            self.invalid += 1
            return
        now = time.monotonic()
        with self._lock:
            before = self._latest.get(chunk)
            rate = 0.0
            if before is not None and before.health.pid == health.pid:
                dt = health.uptime_s - before.health.uptime_s
                sent = sum(health.published.values()) - sum(before.health.published.values())
                rate = sent / dt if dt > 0 else before.rate_hz
            self._latest[chunk] = Heartbeat(health, now, rate)

    def latest(self, service: str) -> Heartbeat | None:
        """Newest heartbeat of ``service`` (CLI name ``ik-solver`` or key chunk ``ik_solver``)."""
        with self._lock:
            return self._latest.get(service.replace("-", "_"))

    def close(self) -> None:
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
            self._session = None


def _tree_sum(pid: int, measure) -> int:
    """``measure(proc)`` (bytes) summed over a process and all its descendants (0 if gone)."""
    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.Error:
        return 0
    total = 0
    for proc in procs:
        with contextlib.suppress(psutil.Error, AttributeError):
            total += measure(proc)
    return total


def tree_rss_bytes(pid: int) -> int:
    """Resident memory of a process and all its descendants (0 if it is gone)."""
    return _tree_sum(pid, lambda proc: proc.memory_info().rss)


def tree_pss_bytes(pid: int) -> int:
    """Proportional set size of a process and all its descendants (0 if it is gone): each
    shared page counted once over the processes that share it, so a sum over a stack counts
    a shared library once, where the RSS sum counts it in every process. Reads
    ``/proc/PID/smaps_rollup`` (~5-15 ms a process on the 2-core demo machine)."""
    return _tree_sum(pid, lambda proc: proc.memory_full_info().pss)


@dataclass
class Row:
    """What the status shows for one process."""

    name: str
    state: str
    pid: int | None
    restarts: int
    rss_bytes: int
    rate_hz: float | None = None
    heartbeat_pid: int | None = None
    heartbeat_age_s: float | None = None
    last_error: str = ""
    detail: dict[str, str] = field(default_factory=dict)
    #: what the kernel runs the process at (``fifo:50``, ``nice:-10``) and what its spec asked
    sched: str = ""
    sched_wanted: str = ""

    def key(self) -> tuple:
        """What counts as a change worth a log line."""
        return (self.state, self.pid, self.restarts, self.heartbeat_pid, self.last_error)


def _mb(n: int) -> str:
    return f"{n / 1e6:.0f}MB"


def render_table(rows: list[Row], total_rss: int, target_rss: int, uptime_s: float) -> str:
    """A compact fixed-width table, one line per process, then the stack's total RSS."""
    lines = [
        f"tmsbot up  {uptime_s:6.0f}s   total RSS {_mb(total_rss)} "
        f"({'within' if total_rss < target_rss else 'OVER'} target {_mb(target_rss)})",
        f"{'process':<20}{'state':<10}{'pid':>8}{'restarts':>9}{'rss':>8}{'pub/s':>8}"
        f"{'hb age':>8}  {'sched':<12}last error",
    ]
    for r in rows:
        rate = "" if r.rate_hz is None else f"{r.rate_hz:.1f}"
        age = "" if r.heartbeat_age_s is None else f"{r.heartbeat_age_s:.1f}s"
        # a process that did not get what it asked for shows it: nice:0!fifo:60
        sched = r.sched if r.sched in ("", r.sched_wanted) else f"{r.sched}!{r.sched_wanted}"
        lines.append(
            f"{r.name:<20}{r.state:<10}{r.pid or '':>8}{r.restarts:>9}{_mb(r.rss_bytes):>8}"
            f"{rate:>8}{age:>8}  {sched:<12}{r.last_error[:60]}"
        )
    return "\n".join(lines)


def status_line(row: Row) -> str:
    """One key=value log line for a process whose status changed."""
    fields = {
        "event": "process_status",
        "process": row.name,
        "state": row.state,
        "pid": row.pid,
        "restarts": row.restarts,
        "rss_mb": round(row.rss_bytes / 1e6, 1),
        "sched": row.sched or None,
        "heartbeat_pid": row.heartbeat_pid,
        "error": json.dumps(row.last_error) if row.last_error else None,
    }
    return " ".join(f"{k}={v}" for k, v in fields.items() if v is not None)
