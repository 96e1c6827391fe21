"""One public port for both Foxglove subprotocols: each connection's upgrade request is read,
the server for the subprotocol it offers picked (:mod:`.negotiate`), and the bytes of both
directions copied between the client and that server on loopback.

Bytes are copied, not WebSocket frames: the chosen server does the whole handshake and protocol
itself, so the SDK's clients see the SDK exactly as before, one loopback hop later.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import Counter
from collections.abc import Mapping

from tmsbot.services.view.negotiate import (
    HEAD_END,
    MAX_REQUEST_HEAD_BYTES,
    Backend,
    backend_for,
    offered_subprotocols,
)

log = logging.getLogger("tmsbot.view")

#: A client that has not sent its whole request head by then is dropped (s).
HEAD_TIMEOUT_S = 10.0
#: Bytes read per copy step: a 512x424 depth image (~0.43 MB) is a few steps.
CHUNK_BYTES = 256 * 1024


class SubprotocolFront:
    """Listens on the public address and hands each connection to a back-end by subprotocol.

    Parameters
    ----------
    backend_ports
        Loopback port of each back-end: ``{"sdk": ..., "websocket_v1": ...}``.
    """

    def __init__(self, backend_ports: Mapping[Backend, int]) -> None:
        missing = {"sdk", "websocket_v1"} - set(backend_ports)
        if missing:
            raise ValueError(f"backend_ports needs a port for {sorted(missing)}")
        self.backend_ports = dict(backend_ports)
        #: Connections handed to each back-end, and those dropped before (bad or no head).
        self.connections: Counter[str] = Counter()
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task] = set()

    async def start(self, host: str, port: int) -> int:
        """Listen on ``host:port`` (0: any free port); returns the port bound."""
        self._server = await asyncio.start_server(
            self._serve, host, port, limit=MAX_REQUEST_HEAD_BYTES
        )
        return self._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        """Stop listening and end every connection."""
        if self._server is not None:
            self._server.close()
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._server is not None:
            await self._server.wait_closed()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        self._tasks.add(task)
        try:
            try:
                head = await asyncio.wait_for(reader.readuntil(HEAD_END), HEAD_TIMEOUT_S)
                backend = backend_for(offered_subprotocols(head))
            except (
                TimeoutError,
                ValueError,
                asyncio.IncompleteReadError,
                asyncio.LimitOverrunError,
                ConnectionError,
            ) as error:
                self.connections["dropped"] += 1
                log.info("event=view_connection_dropped reason=%r", error)
                return
            self.connections[backend] += 1
            up_reader, up_writer = await asyncio.open_connection(
                "127.0.0.1", self.backend_ports[backend], limit=CHUNK_BYTES
            )
            try:
                up_writer.write(head)
                await _copy_both(reader, writer, up_reader, up_writer)
            finally:
                up_writer.close()
        except ConnectionError:
            pass  # the client or the back-end went away: nothing to tell
        finally:
            writer.close()
            self._tasks.discard(task)


async def _copy_both(client_r, client_w, backend_r, backend_w) -> None:
    """Copy bytes both ways until either side closes (then the other is closed too: the
    WebSocket closing handshake has already passed through by then)."""
    copies = [
        asyncio.create_task(_copy(client_r, backend_w)),
        asyncio.create_task(_copy(backend_r, client_w)),
    ]
    try:
        await asyncio.wait(copies, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for copy in copies:
            copy.cancel()
        await asyncio.gather(*copies, return_exceptions=True)


async def _copy(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    with contextlib.suppress(ConnectionError):
        while chunk := await reader.read(CHUNK_BYTES):
            writer.write(chunk)
            await writer.drain()  # a slow reader slows the sender, so nothing piles up here
