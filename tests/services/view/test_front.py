"""One port, both subprotocols: the front before foxglove-sdk's real server and our
foxglove.websocket.v1 server, each client handed to the server of the subprotocol it offers, a
large message copied through intact, bad requests dropped."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
import websockets
from websockets.exceptions import InvalidStatus

from tmsbot.services.view import ws_protocol as wsp
from tmsbot.services.view.front import SubprotocolFront
from tmsbot.services.view.ws_server import FoxgloveV1Server

TIMEOUT_S = 10.0


class Servers:
    """The SDK's server and ours, each with one JSON channel, behind a front."""

    async def __aenter__(self):
        import foxglove

        self.context = foxglove.Context()
        self.sdk = foxglove.start_server(name="sdk side", port=0, context=self.context)
        schema = foxglove.Schema(name="Blob", encoding="jsonschema", data=b"{}")
        self.sdk_channel = foxglove.Channel(
            "/blob", schema=schema, message_encoding="json", context=self.context
        )
        self.v1 = FoxgloveV1Server("v1 side")
        v1_port = await self.v1.start("127.0.0.1", 0)
        self.v1_channel = self.v1.add_channel("/blob", "json", "Blob", "jsonschema", b"{}")
        self.front = SubprotocolFront({"sdk": self.sdk.port, "websocket_v1": v1_port})
        self.url = f"ws://127.0.0.1:{await self.front.start('127.0.0.1', 0)}"
        return self

    async def __aexit__(self, *exc):
        await self.front.stop()
        await self.v1.stop()
        self.sdk.stop()


async def first_message(ws, log) -> bytes:
    """After the serverInfo: subscribe to the one advertised channel and ``log()`` until a
    message arrives (the subscription reaches the server on its own time)."""
    advertise = json.loads(await asyncio.wait_for(ws.recv(), TIMEOUT_S))
    (channel,) = advertise["channels"]
    await ws.send(
        json.dumps({"op": "subscribe", "subscriptions": [{"id": 4, "channelId": channel["id"]}]})
    )
    for _ in range(int(TIMEOUT_S / 0.05)):
        log()
        try:
            frame = await asyncio.wait_for(ws.recv(), 0.05)
        except TimeoutError:
            continue
        subscription_id, _, payload = wsp.parse_message_data(frame)
        assert subscription_id == 4
        return payload
    raise AssertionError("no message through the front")


def test_each_subprotocol_reaches_its_server_through_one_port():
    # 3 MB of JSON: several copy steps, and larger than any one read of the front.
    rng = np.random.default_rng(30)
    payload = json.dumps({"values": rng.integers(0, 10**9, 300_000).tolist()}).encode()
    assert len(payload) > 3_000_000

    async def scenario():
        async with Servers() as servers:
            offers = [
                (["foxglove.sdk.v1"], "foxglove.sdk.v1", "foxglove-sdk-python/"),
                (["foxglove.websocket.v1"], "foxglove.websocket.v1", "tmsbot-view"),
                # The order a newer Lichtblick offers them in; the SDK takes it.
                (["foxglove.websocket.v1", "foxglove.sdk.v1"], "foxglove.sdk.v1", "foxglove-sdk"),
            ]
            for offered, accepted, library in offers:
                async with websockets.connect(
                    servers.url, subprotocols=offered, max_size=None, compression=None
                ) as ws:
                    assert ws.subprotocol == accepted
                    info = json.loads(await asyncio.wait_for(ws.recv(), TIMEOUT_S))
                    assert info["metadata"]["fg-library"].startswith(library), info
                    if accepted == "foxglove.sdk.v1":
                        got = await first_message(ws, lambda: servers.sdk_channel.log(payload))
                    else:
                        got = await first_message(
                            ws, lambda: servers.v1.log(servers.v1_channel, payload, 1)
                        )
                    assert got == payload
            assert servers.front.connections == {"sdk": 2, "websocket_v1": 1}

    asyncio.run(scenario())


def test_no_known_subprotocol_gets_the_sdks_refusal_and_bad_heads_are_dropped():
    async def scenario():
        async with Servers() as servers:
            with pytest.raises(InvalidStatus, match="HTTP 400"):
                await websockets.connect(servers.url, subprotocols=["graphql-ws"])
            port = int(servers.url.rsplit(":", 1)[1])
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(b"NOT A REQUEST\r\n\r\n")
            assert await asyncio.wait_for(reader.read(), TIMEOUT_S) == b""  # closed, no answer
            writer.close()
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(b"GET / HTTP/1.1\r\n" + b"X-Long: " + b"a" * 20_000)  # past the limit
            assert await asyncio.wait_for(reader.read(), TIMEOUT_S) == b""
            writer.close()
            assert servers.front.connections == {"sdk": 1, "dropped": 2}

    asyncio.run(scenario())


def test_the_front_needs_both_backends():
    with pytest.raises(ValueError, match=r"needs a port for \['websocket_v1'\]"):
        SubprotocolFront({"sdk": 1})
