"""``tmsbot run ur-emulator``: an emulated Universal Robots controller over its own simulated
arm, stepped in real time, behind its RTDE, script and dashboard servers."""

from __future__ import annotations

import signal
import threading
import time
from typing import Literal

import numpy as np
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from tmsbot.services.service import Service
from tmsbot.sim.ur_controller import CONTROLLERS, EmulatedArm, URController
from tmsbot.sim.ur_servers import URServers


def run_cycles(arm: EmulatedArm, stop: threading.Event) -> None:
    """Step ``arm`` one control period at a time in real time until ``stop`` is set."""
    dt = arm.dt
    t_next = time.monotonic()
    while not stop.is_set():
        t_next += dt
        delay = t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -10 * dt:  # far behind (the CPU was taken): skip, do not burst
            t_next = time.monotonic()
        arm.step()


# ----- the service ---------------------------------------------------------------------------
class UREmulatorSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TMSBOT_UR_EMULATOR_", extra="forbid")

    host: str = "127.0.0.1"
    series: Literal["e-series", "cb3"] = "e-series"
    model: Literal["ur3", "ur5", "ur10"] = "ur5"
    #: Controller cycle (s); default the series' own (e-Series 0.002, CB3 0.008).
    control_period_s: float | None = Field(default=None, gt=0)
    #: Seconds before a protective stop may be unlocked (5 on a real controller).
    unlock_delay_s: float = Field(default=5.0, ge=0)
    max_joint_speed_rad_s: float = Field(default=3.14, gt=0)
    max_joint_acc_rad_s2: float = Field(default=20.0, gt=0)
    #: A constant external wrench on the tool (N, N m at tool0, base axes), reported as
    #: ``actual_TCP_force``: this arm has no scalp to touch (tests of a driver's force path).
    tcp_force: tuple[float, float, float, float, float, float] = (0.0,) * 6
    q0: tuple[float, float, float, float, float, float] = (
        0.0,
        -1.5708,
        1.5708,
        -1.5708,
        -1.5708,
        0.0,
    )


def make_controller(settings: UREmulatorSettings, q0=None) -> URController:
    """A controller over a fresh simulated arm of ``settings``."""
    from tmsbot.sim.robot import SimRobot

    period = settings.control_period_s or CONTROLLERS[settings.series][1]
    robot = SimRobot(
        settings.model,
        control_period_s=period,
        max_joint_speed_rad_s=(settings.max_joint_speed_rad_s,) * 6,
        max_joint_acc_rad_s2=(settings.max_joint_acc_rad_s2,) * 6,
        q0=np.asarray(settings.q0 if q0 is None else q0),
    )
    controller = URController(
        robot, settings.series, settings.unlock_delay_s, model=settings.model.upper()
    )
    controller.tcp_force = [float(x) for x in settings.tcp_force]
    return controller


class UREmulatorService(Service):
    """``tmsbot run ur-emulator``: a controller over its own simulated arm, stepped in real time.

    A plain arm with no head or camera: for a ``robot-driver --set backend=ur-rtde`` (or any
    ``ur_rtde`` program) to talk to. ``tmsbot demo --robot ur-emulator`` instead runs the
    emulator inside the simulator, over the arm the camera sees.
    """

    name = "ur-emulator"
    Settings = UREmulatorSettings
    controller: URController | None = None

    async def run(self) -> None:
        import asyncio

        controller = await asyncio.to_thread(make_controller, self.settings)
        self.controller = controller
        servers = URServers(controller, self.settings.host).start()
        # SIGUSR1 drops every client connection, as a pulled network cable would (tests).
        asyncio.get_running_loop().add_signal_handler(signal.SIGUSR1, servers.drop_connections)
        stop = threading.Event()
        stepper = threading.Thread(
            target=run_cycles, args=(EmulatedArm(controller), stop), daemon=True
        )
        stepper.start()
        try:
            while True:
                await asyncio.sleep(3600)
        finally:
            stop.set()
            stepper.join(timeout=1.0)
            servers.close()
            controller.robot.close()

    def detail(self) -> dict[str, str]:
        c = self.controller
        if c is None:
            return {}
        return {
            "program_running": str(c.program_running),
            "protective_stop": str(c.protective_since is not None),
            **{k: str(v) for k, v in c.counts.items()},
        }
