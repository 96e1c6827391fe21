"""The service base and the runtime that runs one service as one process.

A service is a class with a pydantic-settings ``Settings`` (env prefix ``TMSBOT_<SERVICE>_``)
and an async :meth:`Service.run`. :func:`serve` opens the bus, publishes a heartbeat every
second and the bus's refusals as safety events (:class:`RefusalEvents`), and stops cleanly on
SIGINT/SIGTERM: the run task is cancelled and the session closed.
"""

from __future__ import annotations

import asyncio
import importlib
import logging
import os
import signal
import time
from dataclasses import dataclass, field
from typing import ClassVar

import psutil
from pydantic_settings import BaseSettings

from tmsbot.schemas.base import now_ns
from tmsbot.schemas.keys import REGISTRY
from tmsbot.schemas.system import Health, SafetyEvent
from tmsbot.services.bus import Bus, BusSettings
from tmsbot.services.bus_exchange import LocalExchange

log = logging.getLogger("tmsbot.service")

#: service name (CLI, hyphenated) -> "module:Class"; modules are imported only when run.
SERVICES: dict[str, str] = {
    "sim": "tmsbot.sim.node:SimService",
    "camera": "tmsbot.services.camera.node:CameraService",
    "head-tracker": "tmsbot.services.head_tracker.node:HeadTrackerService",
    "calibrator": "tmsbot.services.calibrator.node:CalibratorService",
    "ik-solver": "tmsbot.services.ik_solver.node:IkSolverService",
    "motion-compensator": "tmsbot.services.motion_compensator.node:MotionCompensatorService",
    "robot-driver": "tmsbot.services.robot_driver.node:RobotDriverService",
    "recorder": "tmsbot.services.recorder.node:RecorderService",
    "stimulator": "tmsbot.services.stimulator.node:StimulatorService",
    "navigator": "tmsbot.services.navigator.node:NavigatorService",
    "ur-emulator": "tmsbot.sim.ur_emulator:UREmulatorService",
    "phantom": "tmsbot.services.evaluation.node:PhantomLogService",
}

HEARTBEAT_PERIOD_S = 1.0
STOP_TIMEOUT_S = 1.5
#: How often the bus's refusal counts are looked at for safety events.
REFUSAL_PERIOD_S = 0.25


class Service:
    """Base of every service. Subclasses set ``name`` and ``Settings`` and implement ``run``."""

    name: ClassVar[str] = "service"
    Settings: ClassVar[type[BaseSettings]] = BaseSettings

    def __init__(self, settings: BaseSettings, bus: Bus) -> None:
        self.settings = settings
        self.bus = bus
        self.last_error = ""
        self.degraded = False

    @property
    def key_prefix(self) -> str:
        """This service's producer chunk in keys (``head_tracker`` for ``head-tracker``)."""
        return self.name.replace("-", "_")

    async def run(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def detail(self) -> dict[str, str]:
        """Service-specific figures for the heartbeat (strings, kept short)."""
        return {}


def load_service(name: str) -> type[Service]:
    """Import a service class by its CLI name; ValueError lists the known names."""
    if name not in SERVICES:
        raise ValueError(f"unknown service {name!r}; known: {', '.join(SERVICES)}")
    module_name, class_name = SERVICES[name].split(":")
    return getattr(importlib.import_module(module_name), class_name)


def make_settings(cls: type[Service], overrides: dict[str, object] | None = None) -> BaseSettings:
    """Settings from defaults, then env (``TMSBOT_<SERVICE>_*``), then explicit overrides."""
    return cls.Settings(**(overrides or {}))


@dataclass
class RefusalEvents:
    """Turns the bus's refusal counts into safety events, once per change (pure: counts and
    times in, ``(kind, action, detail)`` out).

    A (key, kind) pair becomes *refused* when its count grows (action ``refuse``, the kind of
    refusal as the event's kind: ``invalid``, ``oversized``, ``stale``, ``future``,
    ``replayed``, ``overflow``; ``second_publisher``, said "second publisher on KEY") and
    *over* once it has not grown for ``quiet_s`` (action
    ``resume``). A flood of bad input is one event when it starts and one when it stops.
    """

    quiet_s: float = 2.0
    _seen: dict[tuple[str, str], int] = field(default_factory=dict)
    #: (key, kind) -> (time the count last grew, ns; count when it started)
    _active: dict[tuple[str, str], tuple[int, int]] = field(default_factory=dict)

    def update(self, refused: dict[str, dict[str, int]], t_ns: int) -> list[tuple[str, str, str]]:
        """Events for the counts ``refused`` (key -> kind -> total) seen at ``t_ns``."""
        events = []
        for key_expr, kinds in refused.items():
            for kind, n in kinds.items():
                pair = (key_expr, kind)
                before = self._seen.get(pair, 0)
                self._seen[pair] = n
                if n <= before:
                    continue
                if pair not in self._active:
                    events.append((kind, "refuse", _refused_detail(key_expr, kind)))
                    self._active[pair] = (t_ns, before)
                else:
                    self._active[pair] = (t_ns, self._active[pair][1])
        for pair, (t_last, start) in list(self._active.items()):
            if t_ns - t_last >= self.quiet_s * 1e9:
                del self._active[pair]
                key_expr, kind = pair
                n = self._seen[pair] - start
                events.append(
                    (kind, "resume", f"{key_expr}: {n} {kind} refused, none for {self.quiet_s} s")
                )
        return events


def _refused_detail(key_expr: str, kind: str) -> str:
    if kind == "second_publisher":
        return f"second publisher on {key_expr}"
    return f"{key_expr}: {kind} input refused"


async def _heartbeat(service: Service, bus: Bus, started: float) -> None:
    pub = bus.publisher(f"{service.key_prefix}/health")
    process = psutil.Process()
    while True:
        counts = bus.counters.snapshot()
        pub.put(
            Health(
                header=pub.header(stamp_ns=now_ns(), frame_id="none"),
                service=service.name,
                pid=os.getpid(),
                state="degraded" if service.degraded else "running",
                uptime_s=time.monotonic() - started,
                rss_bytes=process.memory_info().rss,
                received=counts["received"],
                published=counts["published"],
                invalid=counts["invalid"],
                refused=counts["refused"],
                last_error=service.last_error[:512],
                detail=service.detail(),
            )
        )
        await asyncio.sleep(HEARTBEAT_PERIOD_S)


async def _refusals(service: Service, bus: Bus) -> None:
    """Publish the bus's refusals on ``<service>/safety`` as they start and stop (only logged
    for a service with no safety key)."""
    name = f"{service.key_prefix}/safety"
    pub = bus.publisher(name) if name in REGISTRY else None
    events = RefusalEvents()
    while True:
        t_ns = now_ns()
        for kind, action, detail in events.update(bus.counters.snapshot()["refused"], t_ns):
            log.warning("event=input_%s kind=%s detail=%r", action, kind, detail)
            if pub is None:
                continue
            pub.put(
                SafetyEvent(
                    header=pub.header(stamp_ns=t_ns, frame_id="none"),
                    source=service.name,
                    kind=kind,
                    action=action,
                    detail=detail[:512],
                )
            )
        await asyncio.sleep(REFUSAL_PERIOD_S)


async def serve(cls: type[Service], settings: BaseSettings, bus_settings: BusSettings) -> int:
    """Run one service until it returns, fails, or SIGINT/SIGTERM arrives. Returns an exit code."""
    return await serve_composed([(cls, settings)], bus_settings)


#: Services that read the bus with raw subscriptions (every key): in a composed process they
#: would miss their neighbours' messages (LocalExchange hands those only to typed ones).
NOT_COMPOSABLE = ("recorder",)


async def serve_composed(
    entries: list[tuple[type[Service], BaseSettings]], bus_settings: BusSettings
) -> int:
    """Run one or more services in this process until one ends, fails, or SIGINT/SIGTERM.

    With several, they share one zenoh session and hand messages to each other as objects
    (:class:`~tmsbot.services.bus_exchange.LocalExchange`); each keeps its own bus counters,
    heartbeat and refusal events, as if it were its own process. One failing stops them all
    (exit code 1), so a supervisor restarts the container whole. Returns an exit code.
    """
    names = [cls.name for cls, _ in entries]
    if len(set(names)) != len(names):
        raise ValueError(f"a service runs once per process, got {names}")
    if len(entries) > 1 and (bad := [n for n in names if n in NOT_COMPOSABLE]):
        raise ValueError(f"{', '.join(bad)} reads every key raw: run it in its own process")
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    started = time.monotonic()
    code = 0
    exchange = LocalExchange(bus_settings) if len(entries) > 1 else None
    buses = [Bus(bus_settings, service=cls.name, exchange=exchange) for cls, _ in entries]
    mains: dict[asyncio.Task, str] = {}
    helpers: list[asyncio.Task] = []
    try:
        for bus in buses:
            bus.open()
        for (cls, settings), bus in zip(entries, buses, strict=True):
            service = cls(settings, bus)
            log.info("event=service_start service=%s pid=%d", cls.name, os.getpid())
            helpers.append(asyncio.create_task(_heartbeat(service, bus, started)))
            helpers.append(asyncio.create_task(_refusals(service, bus)))
            mains[asyncio.create_task(service.run())] = cls.name
        stopper = asyncio.create_task(stop.wait())
        helpers.append(stopper)
        done, _ = await asyncio.wait({*mains, stopper}, return_when=asyncio.FIRST_COMPLETED)
        for task in done:
            if task in mains and task.exception() is not None:
                error = task.exception()
                log.error(
                    "event=service_failed service=%s error=%r", mains[task], error, exc_info=error
                )
                code = 1
        tasks = {*mains, *helpers}
        for task in tasks:
            task.cancel()
        await asyncio.wait(tasks, timeout=STOP_TIMEOUT_S)
        for name in mains.values():
            log.info("event=service_stop service=%s code=%d", name, code)
    finally:
        for bus in buses:
            bus.close()
    return code


def configure_logging(level: str = "INFO") -> None:
    """One line per event: time, level, logger, then the event's key=value fields."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s %(message)s",
    )
