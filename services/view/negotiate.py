"""Which WebSocket server answers a connection: the subprotocols its upgrade request offers,
read from the raw HTTP request head, decide between foxglove-sdk's and our own.

foxglove-sdk 0.30's server accepts ``foxglove.sdk.v1`` and ``foxglove.sdk.v1.1`` only (its
``rust/foxglove/src/websocket/handshake.rs``; any other offer gets HTTP 400), while the
``@foxglove/ws-protocol`` client, Foxglove Studio 1.x and Lichtblick offer
``foxglove.websocket.v1`` (newer Lichtblick offers both). A request offering an SDK
subprotocol goes to the SDK, so a client offering both gets what it gets from the SDK alone; one
offering only ``foxglove.websocket.v1`` goes to our server; anything else goes to the SDK too,
which refuses it as before.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from tmsbot.services.view.ws_protocol import SUBPROTOCOL as WEBSOCKET_V1

#: What foxglove-sdk 0.30.3's handshake accepts (strings of its compiled extension).
SDK_SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.sdk.v1.1")
#: Longest request head read before a connection is refused (bytes): browsers send ~1-2 kB.
MAX_REQUEST_HEAD_BYTES = 16 * 1024
HEAD_END = b"\r\n\r\n"

Backend = Literal["sdk", "websocket_v1"]


def offered_subprotocols(head: bytes) -> list[str]:
    """The subprotocols a WebSocket upgrade request offers, in order (every
    ``Sec-WebSocket-Protocol`` header, comma-separated values, names matched case-insensitively
    as HTTP asks; values kept as sent).

    Parameters
    ----------
    head
        The request line and headers, up to and including the blank line (``\\r\\n\\r\\n``).

    Raises
    ------
    ValueError
        If ``head`` does not end with the blank line or its first line is no HTTP request line.
    """
    if not head.endswith(HEAD_END):
        raise ValueError("a request head must end with an empty line (\\r\\n\\r\\n)")
    lines = head[: -len(HEAD_END)].decode("latin-1").split("\r\n")
    request = lines[0].split(" ")
    if len(request) != 3 or not request[2].startswith("HTTP/"):
        raise ValueError(f"first line must be 'METHOD PATH HTTP/x', got {lines[0][:80]!r}")
    offered = []
    for line in lines[1:]:
        name, sep, value = line.partition(":")
        if sep and name.strip().lower() == "sec-websocket-protocol":
            offered += [v.strip() for v in value.split(",") if v.strip()]
    return offered


def backend_for(offered: Sequence[str]) -> Backend:
    """``"sdk"`` if an SDK subprotocol is offered (or nothing we serve), ``"websocket_v1"`` if
    ``foxglove.websocket.v1`` is offered without one."""
    if any(protocol in SDK_SUBPROTOCOLS for protocol in offered):
        return "sdk"
    if WEBSOCKET_V1 in offered:
        return "websocket_v1"
    return "sdk"
