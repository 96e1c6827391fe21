"""Bus -> Foxglove WebSocket: the newest sample of each stream key, every queued event, as the
``/viz/*`` channels and as our own JSON channels (small keys only), like a recording.

Zenoh's threads only hand samples to the event loop; the loop keeps the newest payload per
stream key (frames, poses, joint state) and queues command keys (safety events, operator
requests), and a pump converts and sends what arrived, ``rate_hz`` times a second. So a slow
viewer or a burst never queues more than one message per stream key, and clouds and images are
throttled by the converter (``cloud_hz``, ``image_hz``).

Given ``admit`` (:class:`~tmsbot.services.view.admitted.LiveAdmission`), a sample a consumer
of its key would refuse (a second publisher, an invalid, stale or replayed message) is counted
and never shown.

Every channel goes to foxglove-sdk's server (``foxglove.sdk.v1``) and, given a ``mirror``
(:class:`~tmsbot.services.view.ws_server.FoxgloveV1Server`), to the ``foxglove.websocket.v1``
clients too: the same bytes, schemas and log times on both.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from dataclasses import dataclass

from tmsbot.schemas.keys import SMALL_PAYLOAD_BYTES, spec_for_key
from tmsbot.services.bus_admission import ANONYMOUS
from tmsbot.services.recorder.foxglove import FoxgloveConverter, schemas

log = logging.getLogger("tmsbot.view")


@dataclass
class ViewCounts:
    """Samples received from the bus, kept (newest per key or queued), sent to Foxglove."""

    received: int = 0
    refused: int = 0
    replaced: int = 0
    sent: int = 0


class ViewBridge:
    """Converts bus samples and logs them on foxglove-sdk channels (one per ``/viz`` topic).

    Parameters
    ----------
    converter
        Turns samples into Foxglove messages (its ``rig`` picks the rig shown).
    context
        A ``foxglove.Context`` the server was started with (None: the SDK's default).
    mirror
        A second server fed the same channels (``add_channel`` and ``log``, as
        :class:`~tmsbot.services.view.ws_server.FoxgloveV1Server`), or None.
    admit
        ``admit(key_expr, payload, source, recv_ns) -> bool``: whether a consumer would take
        the sample (:class:`~tmsbot.services.view.admitted.LiveAdmission`); None: all shown.
    """

    def __init__(self, converter: FoxgloveConverter, context=None, mirror=None, admit=None) -> None:
        self.converter = converter
        self.mirror = mirror
        self.admit = admit
        #: Channel id on the mirror of each SDK channel's topic.
        self._mirror_ids: dict[str, int] = {}
        self.counts = ViewCounts()
        self._newest: dict[str, tuple[bytes, int]] = {}
        self._queued: list[tuple[str, bytes, int]] = []
        self._context = context
        #: Our own JSON channels (as recorded), so a layout's plots of them work live too.
        self.own_channels: dict[str, object] = {}
        self.channels = {
            topic: self._channel(topic, schema, "protobuf") for topic, schema in schemas().items()
        }

    def on_sample(
        self, key_expr: str, payload: bytes, recv_ns: int, source: str = ANONYMOUS
    ) -> None:
        """On the event loop: keep the newest admitted payload of a stream key, queue a
        command (``source``: the publisher the sample says it comes from)."""
        self.counts.received += 1
        if self.admit is not None and not self.admit(key_expr, payload, source, recv_ns):
            self.counts.refused += 1
            return
        spec = spec_for_key(key_expr)
        if spec is not None and spec.kind == "command":
            self._queued.append((key_expr, payload, recv_ns))
            return
        if key_expr in self._newest:
            self.counts.replaced += 1
        self._newest[key_expr] = (payload, recv_ns)

    def pump(self) -> int:
        """Convert and send everything that arrived since the last pump; returns messages sent."""
        items = self._queued + [(k, p, t) for k, (p, t) in self._newest.items()]
        self._queued, self._newest = [], {}
        sent = 0
        for key_expr, payload, recv_ns in sorted(items, key=lambda item: item[2]):
            channel = self._own_channel(key_expr)
            if channel is not None:
                self._log(channel, payload, recv_ns)
                sent += 1
            for message in self.converter.convert(key_expr, payload, recv_ns):
                self._log(self.channels[message.topic], message.data, message.log_time_ns)
                sent += 1
        self.counts.sent += sent
        return sent

    def _own_channel(self, key_expr: str):
        """The JSON channel of one of our keys (jsonschema of its model), made on first use;
        None for bulk keys (depth and IR frames go as ``/viz/depth`` and ``/viz/ir``)."""
        if key_expr in self.own_channels:
            return self.own_channels[key_expr]
        import foxglove

        from tmsbot.services.recorder.writer import json_schema

        spec = spec_for_key(key_expr)
        channel = None
        if spec is not None and spec.max_payload_bytes <= SMALL_PAYLOAD_BYTES:
            schema = foxglove.Schema(
                name=spec.model.schema_name,
                encoding="jsonschema",
                data=json.dumps(json_schema(spec.model)).encode(),
            )
            channel = self._channel(key_expr, schema, "json")
        self.own_channels[key_expr] = channel
        return channel

    def _channel(self, topic: str, schema, message_encoding: str):
        """An SDK channel, advertised on the mirror too."""
        import foxglove

        channel = foxglove.Channel(
            topic, schema=schema, message_encoding=message_encoding, context=self._context
        )
        if self.mirror is not None:
            self._mirror_ids[topic] = self.mirror.add_channel(
                topic, message_encoding, schema.name, schema.encoding, schema.data
            )
        return channel

    def _log(self, channel, data: bytes, log_time_ns: int) -> None:
        channel.log(data, log_time=log_time_ns)
        if self.mirror is not None:
            self.mirror.log(self._mirror_ids[channel.topic()], data, log_time_ns)

    async def run(self, rate_hz: float, stop: asyncio.Event) -> None:
        """Pump ``rate_hz`` times a second until ``stop`` is set."""
        period = 1.0 / rate_hz
        next_at = time.monotonic()
        while not stop.is_set():
            self.pump()
            next_at += period
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), max(0.0, next_at - time.monotonic()))
