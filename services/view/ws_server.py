"""A Foxglove WebSocket server for the ``foxglove.websocket.v1`` subprotocol, on the
``websockets`` library: the channels the view logs, advertised and sent to the clients that
subscribe to them.

It runs on the view's event loop: :meth:`FoxgloveV1Server.log` (called by the bridge's pump)
only queues a frame for each subscribed client, and one task per client sends what is queued.
A client that reads slower than the view sends loses its oldest messages (counted) once more
than ``max_queued_bytes`` or ``max_queued_messages`` wait, as foxglove-sdk's server drops its
oldest data messages past its backlog; advertisements and status messages are never dropped.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from dataclasses import dataclass, field

from tmsbot.services.view import ws_protocol as wsp

log = logging.getLogger("tmsbot.view")

#: Largest text message taken from a client (bytes): subscribe/unsubscribe lists are small.
MAX_CLIENT_MESSAGE_BYTES = 1024 * 1024
#: The library's own log says "connection open/closed" at INFO for every client; ours says it
#: once, with the subprotocol, and the library keeps its warnings and errors.
_QUIET_LOG = logging.getLogger("tmsbot.view.websockets")
_QUIET_LOG.setLevel(logging.WARNING)


@dataclass
class ServerCounts:
    """Clients seen, messages sent to them, messages dropped for slow clients."""

    clients: int = 0
    sent: int = 0
    dropped: int = 0


@dataclass(eq=False)  # kept in a set: hashed by identity
class _Client:
    connection: object
    #: subscription id -> channel id, and the reverse (one subscription per channel: spec).
    subscriptions: dict[int, int] = field(default_factory=dict)
    by_channel: dict[int, int] = field(default_factory=dict)
    control: deque = field(default_factory=deque)
    data: deque = field(default_factory=deque)
    data_bytes: int = 0
    sent: int = 0
    dropped: int = 0
    wake: asyncio.Event = field(default_factory=asyncio.Event)


class FoxgloveV1Server:
    """Serves logged channels to ``foxglove.websocket.v1`` clients.

    Parameters
    ----------
    name
        Server name shown by the client.
    max_queued_bytes, max_queued_messages
        Per client: past either, its oldest queued data message is dropped.
    """

    def __init__(
        self, name: str, max_queued_bytes: int = 64 * 1024 * 1024, max_queued_messages: int = 1024
    ) -> None:
        if max_queued_bytes <= 0 or max_queued_messages <= 0:
            raise ValueError(
                "max_queued_bytes and max_queued_messages must be > 0, got "
                f"{max_queued_bytes} and {max_queued_messages}"
            )
        self.name = name
        self.max_queued_bytes = max_queued_bytes
        self.max_queued_messages = max_queued_messages
        self.counts = ServerCounts()
        self.channels: dict[int, wsp.ChannelInfo] = {}
        self._session_id = str(time.time_ns())
        self._clients: set[_Client] = set()
        self._server = None

    # ------------------------------------------------------------------ channels (event loop)

    def add_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
    ) -> int:
        """Advertise a channel to every client (now and on connecting); returns its id."""
        info = wsp.ChannelInfo(
            id=len(self.channels) + 1,
            topic=topic,
            encoding=message_encoding,
            schema_name=schema_name,
            schema_encoding=schema_encoding,
            schema=schema_data,
        )
        wsp.schema_text(schema_encoding, schema_data)  # a bad schema fails here, not per client
        self.channels[info.id] = info
        text = wsp.advertise([info])
        for client in self._clients:
            self._queue_control(client, text)
        return info.id

    def log(self, channel_id: int, payload: bytes, log_time_ns: int) -> None:
        """Queue one message of ``channel_id`` for every client subscribed to it."""
        for client in self._clients:
            subscription_id = client.by_channel.get(channel_id)
            if subscription_id is None:
                continue
            frame = wsp.message_data(subscription_id, log_time_ns, payload)
            client.data.append(frame)
            client.data_bytes += len(frame)
            while len(client.data) > 1 and (
                client.data_bytes > self.max_queued_bytes
                or len(client.data) > self.max_queued_messages
            ):
                client.data_bytes -= len(client.data.popleft())
                client.dropped += 1
                self.counts.dropped += 1
            client.wake.set()

    # ------------------------------------------------------------------ serving

    async def start(self, host: str, port: int) -> int:
        """Listen on ``host:port`` (0: any free port); returns the port bound."""
        from websockets.asyncio.server import serve

        self._server = await serve(
            self._serve,
            host,
            port,
            subprotocols=[wsp.SUBPROTOCOL],
            # Images and clouds are already binary: deflate would only spend the view's CPU.
            compression=None,
            max_size=MAX_CLIENT_MESSAGE_BYTES,
            logger=_QUIET_LOG,
        )
        return self._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        """Close every connection and stop listening."""
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    async def _serve(self, connection) -> None:
        from websockets.exceptions import ConnectionClosed

        client = _Client(connection)
        self.counts.clients += 1
        self._queue_control(
            client,
            wsp.server_info(self.name, self._session_id, metadata={"fg-library": "tmsbot-view"}),
        )
        if self.channels:
            self._queue_control(client, wsp.advertise(self.channels.values()))
        self._clients.add(client)
        log.info("event=view_client_open subprotocol=%s", wsp.SUBPROTOCOL)
        sender = asyncio.create_task(self._send_queued(client))
        try:
            async for message in connection:
                self._on_client_message(client, message)
        except ConnectionClosed:
            pass
        finally:
            self._clients.discard(client)
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionClosed):
                await sender
            log.info(
                "event=view_client_closed subprotocol=%s sent=%d dropped=%d",
                wsp.SUBPROTOCOL,
                client.sent,
                client.dropped,
            )

    async def _send_queued(self, client: _Client) -> None:
        while True:
            await client.wake.wait()
            client.wake.clear()
            while client.control or client.data:
                if client.control:
                    await client.connection.send(client.control.popleft())
                    continue
                frame = client.data.popleft()
                client.data_bytes -= len(frame)
                await client.connection.send(frame)
                client.sent += 1
                self.counts.sent += 1

    def _on_client_message(self, client: _Client, message: str | bytes) -> None:
        if isinstance(message, bytes):
            self._queue_control(
                client,
                wsp.status(wsp.ERROR, "binary client messages need capabilities not offered"),
            )
            return
        try:
            request = wsp.parse_client_message(message)
        except ValueError as error:
            self._queue_control(client, wsp.status(wsp.ERROR, str(error)))
            return
        if isinstance(request, wsp.Unsubscribe):
            ended = set()
            for subscription_id in request.subscription_ids:
                channel_id = client.subscriptions.pop(subscription_id, None)
                if channel_id is not None:
                    client.by_channel.pop(channel_id, None)
                    ended.add(subscription_id)
            if ended:  # nothing more of an ended subscription, not even what was queued
                kept = [f for f in client.data if wsp.subscription_of(f) not in ended]
                client.data = deque(kept)
                client.data_bytes = sum(len(f) for f in kept)
            return
        for subscription_id, channel_id in request.subscriptions:
            problem = None
            if channel_id not in self.channels:
                problem = f"no channel {channel_id}"
            elif subscription_id in client.subscriptions:
                problem = f"subscription id {subscription_id} is already in use"
            elif channel_id in client.by_channel:
                problem = f"channel {channel_id} is already subscribed"
            if problem is not None:
                self._queue_control(client, wsp.status(wsp.WARNING, f"subscribe: {problem}"))
                continue
            client.subscriptions[subscription_id] = channel_id
            client.by_channel[channel_id] = subscription_id

    def _queue_control(self, client: _Client, text: str) -> None:
        client.control.append(text)
        client.wake.set()
