"""The foxglove.websocket.v1 server on a real loopback socket, with a client on the websockets
library: advertisements (before and after connecting), subscriptions, message data, refusals,
and a slow client losing its oldest messages only."""

from __future__ import annotations

import asyncio
import contextlib
import json

import pytest
import websockets
from websockets.exceptions import InvalidStatus

from tmsbot.services.view import ws_protocol as wsp
from tmsbot.services.view.ws_server import FoxgloveV1Server

TIMEOUT_S = 5.0


@contextlib.asynccontextmanager
async def serving(name: str, **options):
    """A server started on a free loopback port, stopped on leaving: ``(server, port)``."""
    server = FoxgloveV1Server(name, **options)
    port = await server.start("127.0.0.1", 0)
    try:
        yield server, port
    finally:
        await server.stop()


def connect(port: int):
    """A client offering the foxglove.websocket.v1 subprotocol (``async with connect(port)``)."""
    return websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[wsp.SUBPROTOCOL])


async def recv_json(ws) -> dict:
    message = await asyncio.wait_for(ws.recv(), TIMEOUT_S)
    assert isinstance(message, str), message[:20]
    return json.loads(message)


async def recv_data(ws) -> tuple[int, int, bytes]:
    frame = await asyncio.wait_for(ws.recv(), TIMEOUT_S)
    assert isinstance(frame, bytes), frame
    return wsp.parse_message_data(frame)


async def subscribe(ws, *pairs: tuple[int, int]) -> None:
    subscriptions = [{"id": s, "channelId": c} for s, c in pairs]
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))


async def settle(server: FoxgloveV1Server, channel_id: int, subscribed: bool) -> None:
    """Wait until the server has (or no longer has) a subscriber to ``channel_id``: the
    client's subscribe travels on its own and must arrive before we log."""
    for _ in range(int(TIMEOUT_S / 0.01)):
        if any(channel_id in c.by_channel for c in server._clients) == subscribed:
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"subscription to channel {channel_id} never became {subscribed}")


def test_advertises_sends_subscribed_channels_and_stops_on_unsubscribe():
    async def scenario():
        async with serving("test server") as (server, port):
            tf = server.add_channel(
                "/viz/tf", "protobuf", "foxglove.FrameTransforms", "protobuf", b"\x01\x02"
            )
            async with connect(port) as ws:
                assert ws.subprotocol == wsp.SUBPROTOCOL
                info = await recv_json(ws)
                assert (info["op"], info["name"], info["capabilities"]) == (
                    "serverInfo",
                    "test server",
                    [],
                )
                first = await recv_json(ws)
                assert [c["topic"] for c in first["channels"]] == ["/viz/tf"]
                assert first["channels"][0]["schema"] == "AQI="  # base64 of 01 02
                # A channel made after the client connected is advertised to it then.
                own = server.add_channel(
                    "tmsbot/bench/sim/health", "json", "tmsbot.Health", "jsonschema", b"{}"
                )
                later = await recv_json(ws)
                assert later["channels"][0] == {
                    "id": own,
                    "topic": "tmsbot/bench/sim/health",
                    "encoding": "json",
                    "schemaName": "tmsbot.Health",
                    "schema": "{}",
                    "schemaEncoding": "jsonschema",
                }
                await subscribe(ws, (10, own))
                await settle(server, own, True)
                server.log(tf, b"not subscribed", 1)
                server.log(own, b'{"ok": true}', 1_798_000_000_000_000_000)
                assert await recv_data(ws) == (10, 1_798_000_000_000_000_000, b'{"ok": true}')
                await subscribe(ws, (11, tf))
                await settle(server, tf, True)
                server.log(tf, b"tf bytes", 5)
                assert await recv_data(ws) == (11, 5, b"tf bytes")
                # Queued, then unsubscribed before the sender ran: never sent.
                server.log(own, b'{"queued": true}', 6)
                (client,) = server._clients
                server._on_client_message(client, '{"op": "unsubscribe", "subscriptionIds": [10]}')
                server.log(own, b'{"gone": true}', 7)
                server.log(tf, b"still", 8)
                assert await recv_data(ws) == (11, 8, b"still")
            assert server.counts.sent == 3 and server.counts.clients == 1

    asyncio.run(scenario())


def test_bad_requests_get_a_status_and_the_connection_stays():
    async def scenario():
        async with serving("test") as (server, port):
            channel = server.add_channel("/a", "json", "A", "jsonschema", b"{}")
            async with connect(port) as ws:
                await recv_json(ws), await recv_json(ws)
                await subscribe(ws, (1, 99))
                status = await recv_json(ws)
                assert (status["op"], status["level"]) == ("status", wsp.WARNING)
                assert status["message"] == "subscribe: no channel 99"
                await subscribe(ws, (1, channel))
                await subscribe(ws, (1, channel))
                assert (await recv_json(ws))[
                    "message"
                ] == "subscribe: subscription id 1 is already in use"
                await subscribe(ws, (2, channel))
                assert (await recv_json(ws))[
                    "message"
                ] == f"subscribe: channel {channel} is already subscribed"
                await ws.send(b"\x01\x00\x00\x00\x00")
                status = await recv_json(ws)
                assert (
                    status["level"] == wsp.ERROR and "binary client messages" in status["message"]
                )
                await ws.send('{"op": "setParameters", "parameters": []}')
                assert "unsupported client op 'setParameters'" in (await recv_json(ws))["message"]
                server.log(channel, b"[1]", 3)
                assert await recv_data(ws) == (1, 3, b"[1]")

    asyncio.run(scenario())


def test_a_client_offering_another_subprotocol_is_refused():
    async def scenario():
        async with serving("test") as (server, port):
            with pytest.raises(InvalidStatus, match="HTTP 400"):
                await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])

    asyncio.run(scenario())


def test_a_slow_client_loses_its_oldest_messages_beyond_the_backlog():
    async def scenario():
        async with serving("test", max_queued_messages=3) as (server, port):
            channel = server.add_channel("/a", "json", "A", "jsonschema", b"{}")
            async with connect(port) as ws:
                await recv_json(ws), await recv_json(ws)
                await subscribe(ws, (0, channel))
                await settle(server, channel, True)
                # Ten logs without yielding to the loop: the sender never ran in between.
                for i in range(10):
                    server.log(channel, json.dumps(i).encode(), i)
                got = [await recv_data(ws) for _ in range(3)]
                assert got == [(0, i, json.dumps(i).encode()) for i in (7, 8, 9)]
            assert (server.counts.sent, server.counts.dropped) == (3, 7)

    asyncio.run(scenario())


def test_queue_limits_must_be_positive():
    with pytest.raises(ValueError, match="must be > 0, got 0 and 1024"):
        FoxgloveV1Server("x", max_queued_bytes=0)
