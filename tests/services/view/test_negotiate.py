"""Subprotocol negotiation: the offers read from raw upgrade requests (as browsers and the
websockets library send them) and the back-end each offer goes to."""

from __future__ import annotations

import pytest

from tmsbot.services.view.negotiate import backend_for, offered_subprotocols


def request(*headers: str) -> bytes:
    lines = ["GET / HTTP/1.1", "Host: 127.0.0.1:8765", "Upgrade: websocket", *headers]
    return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1")


def test_offers_are_read_in_order_across_headers_and_case():
    head = request(
        "Sec-WebSocket-Protocol: foxglove.websocket.v1, foxglove.sdk.v1",
        "sec-websocket-protocol:other ,  ",
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
    )
    assert offered_subprotocols(head) == ["foxglove.websocket.v1", "foxglove.sdk.v1", "other"]
    assert offered_subprotocols(request()) == []


def test_a_head_must_be_complete_and_an_http_request():
    with pytest.raises(ValueError, match=r"must end with an empty line"):
        offered_subprotocols(request()[:-2])
    with pytest.raises(ValueError, match="first line must be 'METHOD PATH HTTP/x', got 'hello'"):
        offered_subprotocols(b"hello\r\n\r\n")


@pytest.mark.parametrize(
    ("offered", "backend"),
    [
        (["foxglove.sdk.v1"], "sdk"),
        (["foxglove.sdk.v1.1"], "sdk"),
        # Lichtblick's newest player offers both, the ws-protocol client's first: the SDK
        # takes it, as it would alone.
        (["foxglove.websocket.v1", "foxglove.sdk.v1"], "sdk"),
        (["foxglove.websocket.v1"], "websocket_v1"),
        # Nothing we serve: the SDK answers (HTTP 400), as it did before the front.
        ([], "sdk"),
        (["graphql-ws"], "sdk"),
    ],
)
def test_backend_for(offered, backend):
    assert backend_for(offered) == backend
