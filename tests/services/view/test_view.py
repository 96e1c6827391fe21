"""``tmsbot view`` with the simulator and the camera on a loopback bus: two Foxglove clients on
one port, one offering ``foxglove.sdk.v1`` (foxglove-sdk's server answers), one offering
``foxglove.websocket.v1`` (our server answers), each subscribing to every channel advertised
and decoding its messages with the schema it was advertised with (protobuf from the
FileDescriptorSet, JSON with our registry's model)."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import signal
import time

import numpy as np
import pytest
import websockets

from tmsbot.schemas.keys import spec_for_key
from tmsbot.services.view import ws_protocol as wsp

from support import Processes, connect_bus, free_port, tmsbot_command

pytestmark = [pytest.mark.slow, pytest.mark.e2e]
pytest.importorskip("mcap_protobuf")

RIG = "bench"
VIZ_TOPICS = {
    "/viz/depth",
    "/viz/ir",
    "/viz/camera_calibration",
    "/viz/cloud",
    "/viz/tf",
    "/viz/scene",
    "/viz/log",
}
#: Our own JSON channels the simulator, the camera and the test's safety events must bring.
OWN_TOPICS = {
    f"tmsbot/{RIG}/{name}"
    for name in (
        "sim/truth/state",
        "sim/joint_state",
        "sim/health",
        "camera/intrinsics",
        "camera/health",
        "supervisor/safety",
    )
}
TIMEOUT_S = 120.0


def decoder_for(channel: dict):
    """A decoder of the channel's payloads from what was advertised: protobuf from its
    FileDescriptorSet (base64), JSON by the registry's model of the key (its advertised
    JSON schema must parse too)."""
    from mcap.records import Schema
    from mcap_protobuf.decoder import DecoderFactory

    if channel["encoding"] == "json":
        assert channel["schemaEncoding"] == "jsonschema" and json.loads(channel["schema"])
        model = spec_for_key(channel["topic"]).model
        return lambda payload: model.from_json(payload)
    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
    schema = Schema(
        id=1,
        name=channel["schemaName"],
        encoding="protobuf",
        data=base64.b64decode(channel["schema"]),
    )
    return DecoderFactory().decoder_for("protobuf", schema)


class ViewClient:
    """The client side of the Foxglove WebSocket protocol on the websockets library: subscribes
    to every channel as it is advertised, decodes every message it receives."""

    def __init__(self, subprotocol: str) -> None:
        self.offered = subprotocol
        self.accepted: str | None = None
        self.server_info: dict = {}
        self.channels: dict[int, dict] = {}
        self.decoded: dict[str, list] = {}
        self._subscriptions: dict[int, tuple[str, object]] = {}

    def complete(self) -> bool:
        """Every topic expected is advertised, and every topic advertised has a message."""
        topics = {c["topic"] for c in self.channels.values()}
        return topics >= VIZ_TOPICS | OWN_TOPICS and all(self.decoded.get(t) for t in topics)

    async def run(self, url: str, done, deadline: float) -> None:
        """Receive until ``done()`` or ``deadline`` (loop time)."""
        loop = asyncio.get_running_loop()
        while True:  # the view takes a few seconds to import and listen
            try:
                ws = await websockets.connect(url, subprotocols=[self.offered], max_size=None)
                break
            except OSError:
                if loop.time() > deadline:
                    raise AssertionError(f"no Foxglove server at {url}") from None
                await asyncio.sleep(0.1)
        self.accepted = ws.subprotocol
        async with ws:
            while not done() and loop.time() < deadline:
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    await self._on_text(ws, json.loads(frame))
                elif frame[0] == wsp.MESSAGE_DATA:
                    subscription_id, _log_time_ns, payload = wsp.parse_message_data(frame)
                    topic, decode = self._subscriptions[subscription_id]
                    self.decoded.setdefault(topic, []).append(decode(payload))

    async def _on_text(self, ws, message: dict) -> None:
        if message["op"] == "serverInfo":
            self.server_info = message
        elif message["op"] == "advertise":
            subscriptions = []
            for channel in message["channels"]:
                self.channels[channel["id"]] = channel
                subscription_id = len(self._subscriptions)
                self._subscriptions[subscription_id] = (channel["topic"], decoder_for(channel))
                subscriptions.append({"id": subscription_id, "channelId": channel["id"]})
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        elif message["op"] == "status":
            raise AssertionError(f"{self.offered}: server status {message}")


async def safety_events(port: int, stop: asyncio.Event) -> None:
    """A real SafetyEvent on the bus every 0.5 s (nothing in sim + camera raises one), so the
    view's ``/viz/log`` and its ``supervisor/safety`` channel carry messages."""
    from tmsbot.schemas.keys import key
    from tmsbot.schemas.system import SafetyEvent
    from tmsbot.services.bus import Bus

    async with Bus(connect_bus(port), service="supervisor") as bus:
        publisher = bus.publisher("supervisor/safety")
        while not stop.is_set():
            header = publisher.header(time.time_ns(), "base")
            publisher.put(
                SafetyEvent(
                    header=header,
                    source="supervisor",
                    kind="invalid",
                    action="refuse",
                    detail="a test's event",
                )
            )
            assert publisher.key_expr == key("supervisor/safety", RIG)
            await asyncio.sleep(0.5)


async def both_clients(url: str, bus_port: int) -> list[ViewClient]:
    clients = [ViewClient("foxglove.sdk.v1"), ViewClient(wsp.SUBPROTOCOL)]
    stop = asyncio.Event()
    events = asyncio.create_task(safety_events(bus_port, stop))
    deadline = asyncio.get_running_loop().time() + TIMEOUT_S
    try:
        # Both run until both are complete, so neither stops before a channel the other sees.
        done = lambda: all(c.complete() for c in clients)  # noqa: E731
        await asyncio.gather(*(c.run(url, done, deadline) for c in clients))
    finally:
        stop.set()
        await events
    return clients


@contextlib.contextmanager
def running_view():
    """``tmsbot view``, the simulator and the camera on a fresh loopback bus; yields the view's
    URL, the bus port and the view's process; every process is reaped on leaving."""
    bus_port, ws_port = free_port(), free_port()
    bus_env = {
        "TMSBOT_BUS_CONNECT": json.dumps([f"tcp/127.0.0.1:{bus_port}"]),
        "TMSBOT_BUS_MULTICAST_SCOUTING": "false",
    }
    processes = Processes()
    try:
        view = processes.start(
            [*tmsbot_command(), "view", "--port", str(ws_port), "-l", f"tcp/127.0.0.1:{bus_port}"],
            env={"TMSBOT_BUS_CONNECT": "[]", "TMSBOT_BUS_MULTICAST_SCOUTING": "false"},
        )
        processes.start([*tmsbot_command(), "run", "sim"], env=bus_env)
        processes.start([*tmsbot_command(), "run", "camera"], env=bus_env)
        yield f"ws://127.0.0.1:{ws_port}", bus_port, view
    finally:
        processes.reap()


def stop_view(view) -> dict:
    """SIGTERM the view (it must still be running) and return the summary it prints last."""
    assert view.poll() is None, view.stdout.read().decode(errors="replace")[-3000:]
    view.send_signal(signal.SIGTERM)
    out = view.communicate(timeout=30)[0].decode(errors="replace")
    return json.loads(out.strip().splitlines()[-1])


def test_both_subprotocols_receive_and_decode_every_channel():
    with running_view() as (url, bus_port, view):
        clients = asyncio.run(both_clients(url, bus_port))
        summary = stop_view(view)
    sdk, v1 = clients
    for client in clients:
        counts = {t: len(v) for t, v in client.decoded.items()}
        assert client.complete(), f"{client.offered}: decoded {counts}"
    assert (sdk.accepted, v1.accepted) == ("foxglove.sdk.v1", "foxglove.websocket.v1")
    assert sdk.server_info["metadata"]["fg-library"].startswith("foxglove-sdk-python/")
    assert v1.server_info["metadata"]["fg-library"] == "tmsbot-view"
    topics = [{c["topic"] for c in client.channels.values()} for client in clients]
    assert topics[0] == topics[1], topics[0] ^ topics[1]
    for client in clients:
        check_content(client.decoded)
    assert summary["connections"] == {"sdk": 1, "websocket_v1": 1}, summary
    assert summary["websocket_v1"]["sent"] >= sum(len(v) for v in v1.decoded.values())


def check_content(decoded: dict[str, list]) -> None:
    """What the scene of sim + camera holds, read from decoded messages."""
    children = {t.child_frame_id for m in decoded["/viz/tf"] for t in m.transforms}
    assert {"truth/head", "truth/camera", "truth/coil"} <= children
    head = next(
        t for m in decoded["/viz/tf"] for t in m.transforms if t.child_frame_id == "truth/head"
    )
    assert np.isfinite([head.translation.x, head.translation.y, head.translation.z]).all()
    image = decoded["/viz/depth"][-1]
    assert (image.width, image.height, image.encoding) == (512, 424, "16UC1")
    pixels = np.frombuffer(image.data, dtype="<u2").reshape(424, 512)
    measured = pixels[pixels > 0]
    assert measured.size > 1000 and 500 < np.median(measured) < 2000  # the head, ~1.15 m away
    assert {"head", "coil", "target"} <= {e.id for e in decoded["/viz/scene"][0].entities}
    assert decoded["/viz/cloud"][-1].point_stride > 0 and decoded["/viz/cloud"][-1].data
    assert decoded["/viz/camera_calibration"][-1].width == 512
    assert any("a test's event" in m.message for m in decoded["/viz/log"])
    truth = decoded[f"tmsbot/{RIG}/sim/truth/state"][-1]
    assert np.isfinite(truth.T_base_head.position_m).all()
    assert decoded[f"tmsbot/{RIG}/supervisor/safety"][-1].detail == "a test's event"
