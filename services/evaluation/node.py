"""``tmsbot run phantom``: the phantom robot's joint log as a lab has it (``phantom/joint_state``).

A lab reads its phantom robot with ur_rtde's ``RTDEReceiveInterface(host, frequency)`` (the
same library the robot driver uses): ``getTimestamp()`` (the controller's clock, s),
``getActualQ()``, ``getActualQd()``, ``isProtectiveStopped()``. Each new state goes out stamped
with this host's time of measurement (:class:`~.clock.ControllerClock`), the model it is, and
nothing from the coil robot's side: the evaluation ties the two logs together by their clocks.
"""

from __future__ import annotations

import asyncio
import logging
import time

import numpy as np

from tmsbot.schemas import JointState
from tmsbot.services.evaluation.clock import ControllerClock
from tmsbot.services.evaluation.config import PhantomLogSettings
from tmsbot.services.service import Service

log = logging.getLogger("tmsbot.phantom")


def connect_receive(host: str, frequency_hz: float, timeout_s: float):
    """ur_rtde's receive interface to ``host``, retried while the controller refuses."""
    import rtde_receive

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return rtde_receive.RTDEReceiveInterface(host, frequency_hz)
        except RuntimeError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


class PhantomLogService(Service):
    name = "phantom"
    Settings = PhantomLogSettings

    def __init__(self, settings: PhantomLogSettings, bus) -> None:
        super().__init__(settings, bus)
        self.counts = {"states": 0, "published": 0, "invalid": 0}
        self.receive = None

    async def run(self) -> None:
        s = self.settings
        self.pub = self.bus.publisher("phantom/joint_state", JointState)
        self.receive = await asyncio.to_thread(
            connect_receive, s.host, s.frequency_hz, s.connect_timeout_s
        )
        log.info("event=phantom_connected host=%s model=%s", s.host, s.model)
        clock = ControllerClock(s.clock_window_s)
        offset_ns = round(s.clock_offset_ms * 1e6)
        last = None
        period = s.poll_period_ms / 1000.0
        try:
            while True:
                await asyncio.sleep(period)
                receive = self.receive
                if not receive.isConnected():
                    raise RuntimeError(f"RTDE link to the phantom at {s.host} lost")
                timestamp = float(receive.getTimestamp())
                if timestamp == last:
                    continue
                received_ns = time.time_ns()
                last = timestamp
                self.counts["states"] += 1
                q = np.asarray(receive.getActualQ(), dtype=np.float64)
                qd = np.asarray(receive.getActualQd(), dtype=np.float64)
                stamp_ns = clock.stamp_ns(timestamp, received_ns) + offset_ns
                try:
                    message = JointState(
                        header=self.pub.header(stamp_ns, "phantom_joints"),
                        model=s.model,
                        position_rad=tuple(q.tolist()),
                        velocity_rad_s=tuple(qd.tolist()),
                        protective_stop=bool(receive.isProtectiveStopped()),
                        settled=bool(np.abs(qd).max() < 2e-3),
                    )
                except ValueError:
                    self.counts["invalid"] += 1
                    continue
                self.pub.put(message)
                self.counts["published"] += 1
        finally:
            self.receive.disconnect()

    def detail(self) -> dict[str, str]:
        return {k: str(v) for k, v in self.counts.items()}
