"""The service base and the runtime that runs one service as one process.

A service is a class with a pydantic-settings ``Settings`` (env prefix ``TMSBOT_<SERVICE>_``)
and an async :meth:`Service.run`. :func:`serve` opens the bus, publishes a heartbeat every
second, and stops cleanly on SIGINT/SIGTERM: the run task is cancelled and the session closed.
"""

from __future__ import annotations

import asyncio
import importlib
import logging
import os
import signal
import time
from typing import ClassVar

import psutil
from pydantic_settings import BaseSettings

from tmsbot.schemas.base import now_ns
from tmsbot.schemas.system import Health
from tmsbot.services.bus import Bus, BusSettings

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
}

HEARTBEAT_PERIOD_S = 1.0
STOP_TIMEOUT_S = 1.5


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


async def _heartbeat(service: Service, bus: Bus, started: float) -> None:
    pub = bus.publisher(f"{service.key_prefix}/health")
    process = psutil.Process()
    while True:
        pub.put(
            Health(
                header=pub.header(stamp_ns=now_ns(), frame_id="none"),
                service=service.name,
                pid=os.getpid(),
                state="degraded" if service.degraded else "running",
                uptime_s=time.monotonic() - started,
                rss_bytes=process.memory_info().rss,
                received=dict(bus.counters.received),
                published=dict(bus.counters.published),
                invalid=dict(bus.counters.invalid),
                last_error=service.last_error[:512],
                detail=service.detail(),
            )
        )
        await asyncio.sleep(HEARTBEAT_PERIOD_S)


async def serve(cls: type[Service], settings: BaseSettings, bus_settings: BusSettings) -> int:
    """Run one service until it returns, fails, or SIGINT/SIGTERM arrives. Returns an exit code."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    started = time.monotonic()
    code = 0
    async with Bus(bus_settings, service=cls.name) as bus:
        service = cls(settings, bus)
        log.info("event=service_start service=%s pid=%d", cls.name, os.getpid())
        heartbeat = asyncio.create_task(_heartbeat(service, bus, started))
        main = asyncio.create_task(service.run())
        stopper = asyncio.create_task(stop.wait())
        done, _ = await asyncio.wait({main, stopper}, return_when=asyncio.FIRST_COMPLETED)
        if main in done and main.exception() is not None:
            error = main.exception()
            log.error("event=service_failed service=%s error=%r", cls.name, error, exc_info=error)
            code = 1
        for task in (main, heartbeat, stopper):
            task.cancel()
        await asyncio.wait({main, heartbeat, stopper}, timeout=STOP_TIMEOUT_S)
        log.info("event=service_stop service=%s code=%d", cls.name, code)
    return code


def configure_logging(level: str = "INFO") -> None:
    """One line per event: time, level, logger, then the event's key=value fields."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s %(message)s",
    )
