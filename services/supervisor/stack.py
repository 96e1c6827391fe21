"""The launch spec: read ``stack.toml`` (stdlib tomllib) into validated pydantic models.

Errors name the bad entry: ``stack.toml: process 'sim': restart.backoff_max_s: ...``.
"""

from __future__ import annotations

import re
import shlex
import sys
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

_NAME = re.compile(r"^[a-z][a-z0-9-]*$")


class StackError(ValueError):
    """The stack file is missing, not TOML, or does not validate."""


class RestartPolicy(BaseModel):
    """When and how fast a process that ended is started again.

    The n-th restart within ``window_s`` waits ``min(backoff_initial_s * 2**(n-1), backoff_max_s)``;
    past ``max_restarts`` restarts within ``window_s`` the process is left failed.
    """

    model_config = ConfigDict(extra="forbid")

    policy: Literal["always", "on-failure", "never"] = "on-failure"
    backoff_initial_s: float = Field(default=0.5, gt=0)
    backoff_max_s: float = Field(default=30.0, gt=0)
    max_restarts: int = Field(default=5, ge=0)
    window_s: float = Field(default=60.0, gt=0)

    @model_validator(mode="after")
    def _backoff_order(self) -> RestartPolicy:
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError(
                f"backoff_max_s ({self.backoff_max_s}) must be >= backoff_initial_s "
                f"({self.backoff_initial_s})"
            )
        return self

    def delay_s(self, restart_number: int) -> float:
        """Back-off before restart number ``restart_number`` (1 for the first)."""
        return min(self.backoff_initial_s * 2.0 ** max(restart_number - 1, 0), self.backoff_max_s)


class ProcessSpec(BaseModel):
    """One process of the stack."""

    model_config = ConfigDict(extra="forbid")

    name: str
    #: argv, or one string split like a shell would; a leading ``tmsbot`` runs this
    #: interpreter's CLI (no console script needed on PATH).
    command: list[str]
    env: dict[str, str] = Field(default_factory=dict)
    depends_on: list[str] = Field(default_factory=list)
    restart: RestartPolicy | None = None
    #: Service whose heartbeat (``tmsbot/<rig>/<heartbeat>/health``) reports on this process;
    #: default: the service of ``tmsbot run SERVICE``, none for other commands.
    heartbeat: str | None = None
    #: ``host:port`` that accepts TCP connections once the process is ready (the router).
    ready_tcp: str | None = None
    #: Dependants wait at most this long for this process to be ready.
    ready_timeout_s: float = Field(default=20.0, gt=0)
    #: Watchdog: a running process whose heartbeat has been heard and then stays silent this
    #: long (s) is killed and restarted by its policy: a process that hangs, or whose bus
    #: session never rejoined after a stall (zenoh issue #2806, open upstream). None (the
    #: default): off. On for every process, it once killed the head tracker during the demo's
    #: calibration, whose loop a re-acquisition on every frame kept from sending heartbeats
    #: (since paced, and every subscription loop now yields between messages); not yet run on
    #: for every process through a whole test suite, so still off by default.
    watchdog_s: float | None = Field(default=None, gt=0)
    enabled: bool = True
    #: After its SIGTERM, SIGKILL this process only after this long (s); None: the stack's
    #: ``stop_timeout_s``. The recorder writes its whole queue (up to ``max_queue_bytes``)
    #: before it finishes the file, which under load took longer than the stack's 5 s.
    stop_timeout_s: float | None = Field(default=None, gt=0)
    #: Scheduling niceness (-20 .. 19): the latency-critical chain runs below 0, the recorder
    #: and the calibrator above, so two cores serve the loop first. Below 0 needs root.
    nice: int = Field(default=0, ge=-20, le=19)
    #: Scheduling class: "other" (the kernel's fair scheduler, ordered by ``nice``), or the
    #: real-time "fifo" / "rr" at ``rt_priority`` (needs root or CAP_SYS_NICE; refused, the
    #: process runs at ``nice`` and the status says so). See supervisor/scheduling.py.
    sched: Literal["other", "fifo", "rr"] = "other"
    rt_priority: int = Field(default=0, ge=0, le=99)
    #: CPU affinity (CPU numbers); None: any CPU.
    cpus: list[int] | None = None

    @field_validator("name")
    @classmethod
    def _name(cls, value: str) -> str:
        if not _NAME.match(value):
            raise ValueError(f"name must match [a-z][a-z0-9-]*, got {value!r}")
        return value

    @field_validator("command", mode="before")
    @classmethod
    def _split(cls, value: object) -> object:
        return shlex.split(value) if isinstance(value, str) else value

    @field_validator("command")
    @classmethod
    def _non_empty(cls, value: list[str]) -> list[str]:
        if not value or not value[0]:
            raise ValueError("command must not be empty")
        return value

    @field_validator("ready_tcp")
    @classmethod
    def _host_port(cls, value: str | None) -> str | None:
        if value is not None:
            host, _, port = value.rpartition(":")
            if not host or not port.isdigit():
                raise ValueError(f"ready_tcp must be host:port, got {value!r}")
        return value

    @model_validator(mode="after")
    def _realtime_priority(self) -> ProcessSpec:
        if self.sched in ("fifo", "rr") and not 1 <= self.rt_priority <= 99:
            raise ValueError(f"sched {self.sched} needs rt_priority 1-99, got {self.rt_priority}")
        if self.sched == "other" and self.rt_priority:
            raise ValueError("rt_priority is for sched fifo or rr, not other")
        return self

    @model_validator(mode="after")
    def _default_heartbeat(self) -> ProcessSpec:
        cmd = self.command
        if self.heartbeat is None and len(cmd) >= 3 and cmd[0] == "tmsbot" and cmd[1] == "run":
            self.heartbeat = cmd[2]
        return self

    def services(self) -> list[str]:
        """The services a ``tmsbot run A [B ...]`` process runs (several: composed); [] for
        any other command."""
        cmd = self.command
        if len(cmd) < 3 or cmd[0] != "tmsbot" or cmd[1] != "run":
            return []
        names = []
        for arg in cmd[2:]:
            if arg.startswith("-"):
                break
            names.append(arg)
        return names

    def argv(self) -> list[str]:
        """The argv to execute (``tmsbot`` -> ``python -m tmsbot.services.cli``)."""
        if self.command[0] == "tmsbot":
            return [sys.executable, "-m", "tmsbot.services.cli", *self.command[1:]]
        return list(self.command)


class StackSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    rig: str = "bench"
    #: After SIGTERM to every process group, SIGKILL what is left after this long.
    stop_timeout_s: float = Field(default=5.0, gt=0)
    #: Environment given to every process (each process's own ``env`` wins).
    env: dict[str, str] = Field(default_factory=dict)
    #: The secured bus on mutual TLS (``tmsbot demo`` / ``tmsbot up``; nothing with
    #: ``--open``): a lab CA and a certificate per lab host, made at the first TLS start in
    #: the user's state folder and kept, and every process presenting its user's host's
    #: certificate, so the router's access control binds each user to its host's name too.
    tls: bool = False


class Stack(BaseModel):
    """The whole launch spec: settings, restart defaults, processes in start order."""

    model_config = ConfigDict(extra="forbid")

    stack: StackSettings = Field(default_factory=StackSettings)
    defaults: RestartPolicy = Field(default_factory=RestartPolicy, alias="restart")
    process: list[ProcessSpec]

    @model_validator(mode="after")
    def _graph(self) -> Stack:
        names = [p.name for p in self.process]
        seen: set[str] = set()
        for name in names:
            if name in seen:
                raise ValueError(f"process {name!r} is defined twice")
            seen.add(name)
        for proc in self.process:
            for dep in proc.depends_on:
                if dep not in seen:
                    raise ValueError(f"process {proc.name!r} depends on unknown {dep!r}")
                if dep == proc.name:
                    raise ValueError(f"process {proc.name!r} depends on itself")
            if proc.restart is None:
                proc.restart = self.defaults.model_copy()
        self.start_order()  # raises on a cycle
        return self

    def by_name(self) -> dict[str, ProcessSpec]:
        return {p.name: p for p in self.process}

    def start_order(self, only: list[str] | None = None) -> list[ProcessSpec]:
        """Enabled processes, dependencies first, file order otherwise.

        ``only`` keeps the named processes and what they depend on (transitively).
        Raises ValueError on a dependency cycle or an unknown name in ``only``.
        """
        table = self.by_name()
        wanted: set[str]
        if only:
            unknown = [n for n in only if n not in table]
            if unknown:
                raise ValueError(f"unknown process {unknown}; known: {', '.join(table)}")
            wanted, todo = set(), list(only)
            while todo:
                name = todo.pop()
                if name not in wanted:
                    wanted.add(name)
                    todo.extend(table[name].depends_on)
        else:
            wanted = {p.name for p in self.process if p.enabled}
        order: list[ProcessSpec] = []
        placed: set[str] = set()
        visiting: list[str] = []

        def place(name: str) -> None:
            if name in placed:
                return
            if name in visiting:
                cycle = " -> ".join([*visiting[visiting.index(name) :], name])
                raise ValueError(f"dependency cycle: {cycle}")
            visiting.append(name)
            for dep in table[name].depends_on:
                place(dep)
            visiting.pop()
            placed.add(name)
            if name in wanted:
                order.append(table[name])

        for proc in self.process:
            place(proc.name)
        return order


def _describe(error: ValidationError, raw: dict, source: str) -> str:
    lines = [f"{source}: invalid stack file"]
    processes = raw.get("process") if isinstance(raw.get("process"), list) else []
    for item in error.errors():
        loc = list(item.get("loc", ()))
        where = ""
        if len(loc) >= 2 and loc[0] == "process" and isinstance(loc[1], int):
            entry = processes[loc[1]] if loc[1] < len(processes) else {}
            name = entry.get("name") if isinstance(entry, dict) else None
            where = f"process {name!r}" if name else f"process #{loc[1] + 1}"
            loc = loc[2:]
        field = ".".join(str(p) for p in loc)
        prefix = ": ".join(p for p in (where, field) if p)
        message = item.get("msg", "invalid").removeprefix("Value error, ")
        lines.append(f"  {prefix + ': ' if prefix else ''}{message}")
    return "\n".join(lines)


def parse_stack(text: str, source: str = "stack.toml") -> Stack:
    """Parse and validate stack TOML text; StackError names the bad entry and field."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise StackError(f"{source}: not valid TOML: {error}") from error
    try:
        return Stack.model_validate(raw)
    except ValidationError as error:
        raise StackError(_describe(error, raw, source)) from None


def load_stack(path: Path | str) -> Stack:
    """Read and validate a stack file (StackError if missing or invalid)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise StackError(f"{path}: cannot read stack file: {error}") from error
    return parse_stack(text, str(path))
