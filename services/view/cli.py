"""``tmsbot view``: the live loop in Foxglove or Lichtblick (ws://localhost:8765, either
Foxglove WebSocket subprotocol)."""

import asyncio
import json
import signal
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add ``view`` to the main ``tmsbot`` app."""
    from tmsbot.services.cli_options import bus_options

    @app.command()
    @bus_options()
    def view(
        port: Annotated[int, typer.Option(help="Foxglove WebSocket port.")] = 8765,
        host: Annotated[
            str, typer.Option(help="Address the WebSocket server binds.")
        ] = "127.0.0.1",
        rate: Annotated[float, typer.Option(help="Sends per second (newest of each key).")] = 30.0,
        cloud_hz: Annotated[float, typer.Option(help="Depth clouds per second.")] = 5.0,
        image_hz: Annotated[float, typer.Option(help="Depth and IR images per second.")] = 15.0,
        robot: Annotated[
            str, typer.Option(help="Arm drawn from its URDF: ur3, ur5, ur10.")
        ] = "ur5",
        seconds: Annotated[
            float | None, typer.Option(help="Stop after this long (default: SIGINT/SIGTERM).")
        ] = None,
        bus_config=None,
    ) -> None:
        """Bridge the bus to Foxglove: 3D scene (frames, arm, head, coil, depth cloud), depth
        and IR images, safety log. Open Foxglove (or Lichtblick), connect to ws://HOST:PORT,
        load deploy/foxglove/tmsbot.json as the layout. The port serves both Foxglove
        WebSocket subprotocols: foxglove.sdk.v1 (foxglove-sdk's server) and
        foxglove.websocket.v1 (Foxglove Studio 1.x, Lichtblick, @foxglove/ws-protocol)."""
        import foxglove

        from tmsbot.services.bus import Bus
        from tmsbot.services.recorder.foxglove import FoxgloveConverter
        from tmsbot.services.service import configure_logging
        from tmsbot.services.view.admitted import LiveAdmission
        from tmsbot.services.view.bridge import ViewBridge
        from tmsbot.services.view.front import SubprotocolFront
        from tmsbot.services.view.ws_server import FoxgloveV1Server

        configure_logging("INFO")
        context = foxglove.Context()
        # Both servers listen on loopback only; the front alone binds the address asked for.
        sdk_server = foxglove.start_server(name="tmsbot", host="127.0.0.1", port=0, context=context)

        async def main() -> dict:
            stop = asyncio.Event()
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, stop.set)
            if seconds is not None:
                loop.call_later(seconds, stop.set)
            v1_server = FoxgloveV1Server(name="tmsbot")
            front = SubprotocolFront(
                {"sdk": sdk_server.port, "websocket_v1": await v1_server.start("127.0.0.1", 0)}
            )
            bound_port = await front.start(host, port)
            converter = FoxgloveConverter(
                cloud_hz=cloud_hz, image_hz=image_hz, robot_model=robot, rig=bus_config.rig
            )
            bridge = ViewBridge(converter, context, mirror=v1_server)
            admission = None
            try:
                async with Bus(bus_config, service="view") as bus:
                    # Shown only what a consumer would take: a forger's samples are counted.
                    bridge.admit = admission = LiveAdmission(bus)
                    bus.subscribe_raw(
                        f"tmsbot/{bus_config.rig}/**", bridge.on_sample, with_source=True
                    )
                    typer.echo(
                        f"event=view_up url=ws://{host}:{bound_port} rig={bus_config.rig} "
                        "subprotocols=foxglove.sdk.v1,foxglove.websocket.v1",
                        err=True,
                    )
                    await bridge.run(rate, stop)
            finally:
                await front.stop()
                await v1_server.stop()
            return {
                "received": bridge.counts.received,
                "refused": admission.refused() if admission is not None else {},
                "sent": bridge.counts.sent,
                "convert_errors": converter.errors,
                "connections": dict(front.connections),
                "websocket_v1": {
                    "sent": v1_server.counts.sent,
                    "dropped": v1_server.counts.dropped,
                },
            }

        try:
            counts = asyncio.run(main())
        finally:
            sdk_server.stop()
        typer.echo(json.dumps(counts))
