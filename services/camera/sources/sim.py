"""The simulator's frames as a camera source: ``sim/depth`` and ``sim/ir`` relayed from the bus."""

from __future__ import annotations

import asyncio

from tmsbot.schemas import DepthFrame, InfraredFrame
from tmsbot.services.camera.sources.playback import Emit


class SimSource:
    """Frames the simulator publishes on ``sim/depth`` and ``sim/ir``.

    The simulator's stamp is kept (it is the measurement time) and becomes the source stamp.
    Only the newest frame of each key is taken up, so a slow consumer skips, never queues.
    With ``on_arrival`` a depth frame is emitted on the bus's receiving thread as soon as it
    is admitted (``emit`` must then be safe against the loop), not once the event loop has
    woken for it.
    """

    name = "sim"

    def __init__(self, bus, on_arrival: bool = False) -> None:
        self.bus = bus
        self.on_arrival = on_arrival

    async def run(self, emit: Emit) -> None:
        ir = self.bus.subscribe("sim/ir", InfraredFrame)
        if not self.on_arrival:
            depth = self.bus.subscribe("sim/depth", DepthFrame)
            await asyncio.gather(self._relay(depth, emit), self._relay(ir, emit))
            return

        def relay(frame: DepthFrame, recv_ns: int) -> None:
            emit(frame, frame.header.stamp_ns, frame.header.stamp_ns, recv_ns=recv_ns)

        self.bus.subscribe("sim/depth", DepthFrame, callback=relay)
        await self._relay(ir, emit)

    @staticmethod
    async def _relay(sub, emit: Emit) -> None:
        async for frame in sub:
            emit(frame, frame.header.stamp_ns, frame.header.stamp_ns, recv_ns=sub.last_recv_ns)

    def detail(self) -> dict[str, str]:
        return {}
