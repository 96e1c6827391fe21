"""The bus runtime: a zenoh session bridged into asyncio, with typed publish and subscribe.

zenoh-python calls subscriber callbacks on its own threads. A callback here only copies the
payload and hands it to the event loop (``loop.call_soon_threadsafe``); decoding and validation
happen in the loop, lazily for streams (only the newest sample of a stream is ever decoded).
A payload that fails validation is counted, logged once per key and kind of error, and dropped.
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Generic, Literal, TypeVar

import zenoh
from pydantic import Field, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from tmsbot.schemas.base import Header, Message, now_ns
from tmsbot.schemas.keys import DEFAULT_RIG, REGISTRY, check_rig, key
from tmsbot.schemas.sensors import DepthFrame, InfraredFrame, PointCloud

log = logging.getLogger("tmsbot.bus")

M = TypeVar("M", bound=Message)

_BULK_MODELS = (DepthFrame, InfraredFrame, PointCloud)

#: The default one-machine bus: every process connects to a router on loopback.
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


class BusSettings(BaseSettings):
    """How a process joins the bus (env prefix ``TMSBOT_BUS_``; lists as JSON)."""

    model_config = SettingsConfigDict(env_prefix="TMSBOT_BUS_", extra="forbid")

    rig: str = DEFAULT_RIG
    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    multicast_scouting: bool = False
    #: A zenoh JSON5 config file; its settings apply, and only the fields above that are given
    #: explicitly (env vars, flags) override them.
    config_file: Path | None = None
    #: Username and password for zenoh's usrpwd authentication (secured deployments).
    user: str | None = None
    password: str | None = None


#: See :func:`zenoh_config`; deploy/zenoh/peer.json5 says the same.
GOSSIP_AUTOCONNECT_STRATEGY = {"peer": {"to_router": "always", "to_peer": "greater-zid"}}


def zenoh_config(settings: BusSettings) -> zenoh.Config:
    """Translate settings into a ``zenoh.Config`` (config file first, then explicit fields)."""
    if settings.config_file:
        # The file decides; only fields given explicitly (env, flags) override it.
        conf = zenoh.Config.from_file(str(settings.config_file))
        given = settings.model_fields_set
    else:
        conf = zenoh.Config()
        given = {"mode", "multicast_scouting", "connect", "listen"}
    if "mode" in given:
        conf.insert_json5("mode", json.dumps(settings.mode))
    if "multicast_scouting" in given:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    if "connect" in given and settings.connect:
        conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if "listen" in given and settings.listen:
        conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    if not settings.config_file:
        # Peers that learn of each other by gossip dial one way only (the greater zenoh id
        # dials). Both dialing let a session whose lease expired on one side (a process
        # stalled past the 10 s lease) be merged into the stale transport on reconnect: in
        # the fault suite the ik-solver came back but never again received the compensator's
        # goals (zenoh issue eclipse-zenoh/zenoh#2806, open upstream).
        conf.insert_json5(
            "scouting/gossip/autoconnect_strategy", json.dumps(GOSSIP_AUTOCONNECT_STRATEGY)
        )
    if settings.user is not None:
        conf.insert_json5(
            "transport/auth/usrpwd",
            json.dumps({"user": settings.user, "password": settings.password or ""}),
        )
    return conf


class Counters:
    """Per-key message counts, the figures a heartbeat reports."""

    def __init__(self) -> None:
        self.received: collections.Counter[str] = collections.Counter()
        self.published: collections.Counter[str] = collections.Counter()
        self.invalid: collections.Counter[str] = collections.Counter()
        self.dropped: collections.Counter[str] = collections.Counter()
        self._logged: set[tuple[str, str]] = set()

    def record_invalid(self, key_expr: str, error: Exception) -> None:
        self.invalid[key_expr] += 1
        kind = _error_kind(error)
        if (key_expr, kind) not in self._logged:
            self._logged.add((key_expr, kind))
            log.warning(
                "event=invalid_message key=%s kind=%s detail=%r (further ones counted only)",
                key_expr,
                kind,
                str(error).splitlines()[:3],
            )


def _error_kind(error: Exception) -> str:
    if isinstance(error, ValidationError):
        first = error.errors()[0]
        loc = ".".join(str(p) for p in first.get("loc", ()))
        return f"{first.get('type', 'invalid')}@{loc}"
    return type(error).__name__


class Publisher(Generic[M]):
    """Typed publisher for one key: stamps ``sent_ns`` and numbers headers."""

    def __init__(self, bus: Bus, key_expr: str, model: type[M], reliable: bool) -> None:
        self.key_expr = key_expr
        self.model = model
        self._bus = bus
        self._seq = 0
        self._zpub = bus.session.declare_publisher(
            key_expr,
            congestion_control=zenoh.CongestionControl.BLOCK
            if reliable
            else zenoh.CongestionControl.DROP,
            express=True,
        )

    def header(self, stamp_ns: int, frame_id: str, source_stamp_ns: int = 0) -> Header:
        """A header with this publisher's next sequence number."""
        header = Header(
            stamp_ns=stamp_ns, seq=self._seq, frame_id=frame_id, source_stamp_ns=source_stamp_ns
        )
        self._seq += 1
        return header

    def put(self, message: M) -> None:
        """Publish ``message`` (its header's ``sent_ns`` is set to now)."""
        header = getattr(message, "header", None)
        if isinstance(header, Header):
            header.sent_ns = now_ns()
        self._zpub.put(message.to_json())
        self._bus.counters.published[self.key_expr] += 1

    def put_raw(self, payload: bytes) -> None:
        """Publish bytes as they are (fault injection, playback)."""
        self._zpub.put(payload)
        self._bus.counters.published[self.key_expr] += 1

    @property
    def matched(self) -> bool:
        """True while at least one subscriber (here or on a peer) matches this key."""
        return bool(self._zpub.matching_status.matching)

    async def wait_matched(self, timeout: float) -> None:
        """Wait until a subscriber matches this key; raises TimeoutError after ``timeout`` s.

        A put before a remote subscriber's declaration has reached this session goes nowhere;
        a one-shot sender (a test, a tool sending one request) waits here first.
        """
        async with asyncio.timeout(timeout):
            while not self.matched:
                await asyncio.sleep(0.02)

    def close(self) -> None:
        self._zpub.undeclare()


class Subscription(Generic[M]):
    """Typed subscription to one key.

    ``latest=True`` (streams): only the newest sample is kept; ``await get()`` returns the newest
    valid message not yet returned. ``latest=False`` (commands): every sample is queued (up to
    ``maxsize``; past that the oldest is dropped and counted).

    ``eager`` (default): validate each sample on arrival, so every bad one is counted and none
    replaces the newest good one (a flood of bad frames cannot starve a consumer). A depth frame
    decodes in ~0.3 ms, 1 % of a core at 30 Hz. ``eager=False`` decodes only what is taken.

    ``wake=False`` (streams only read with :meth:`peek`, e.g. a 125 Hz robot state that a 30 Hz
    consumer looks up): each sample is validated and counted on zenoh's thread and kept as the
    newest, without waking the event loop. Waking it 125 times a second cost the ik-solver
    and the compensator a third of their CPU time, and the head tracker time mid-frame.
    :meth:`get` then polls. With ``latest=False`` too, every valid sample is queued (with its
    receive time) for a loop that drains them on its own clock (:meth:`drain`): a simulated
    controller that must see each set-point at the time it arrived, even when it ran late.
    """

    def __init__(
        self,
        bus: Bus,
        key_expr: str,
        model: type[M],
        latest: bool,
        maxsize: int = 1024,
        eager: bool = True,
        wake: bool = True,
    ) -> None:
        self.key_expr = key_expr
        self.model = model
        self.latest_mode = latest
        self.eager = eager
        self.wake = wake
        #: wake=False: (message, recv_ns) of the newest valid sample, set on zenoh's thread in
        #: one assignment; the loop copies it into _last when it reads.
        self._slot: tuple[M, int] | None = None
        self._taken_recv_ns = 0
        self._bus = bus
        self._pending: collections.deque[tuple[bytes | M, int]] = collections.deque(
            maxlen=1 if latest else maxsize
        )
        self._event = asyncio.Event()
        self._last: M | None = None
        self._last_recv_ns = 0
        self._closed = False
        loop = bus.loop

        def on_sample(sample: zenoh.Sample) -> None:
            # zenoh thread: copy and hand over, nothing else.
            payload = sample.payload.to_bytes()
            loop.call_soon_threadsafe(self._push, payload, time.time_ns())

        def on_sample_unwoken(sample: zenoh.Sample) -> None:
            # zenoh thread: validate, then keep the newest or queue (the loop only reads).
            recv_ns = time.time_ns()
            self._bus.counters.received[self.key_expr] += 1
            message = self._decode(sample.payload.to_bytes())
            if message is None:
                return
            if self.latest_mode:
                self._slot = (message, recv_ns)
                return
            if len(self._pending) == self._pending.maxlen:
                self._bus.counters.dropped[self.key_expr] += 1
            self._pending.append((message, recv_ns))  # deque.append: atomic

        callback = on_sample if wake else on_sample_unwoken
        self._zsub = bus.session.declare_subscriber(key_expr, callback)

    def _decode(self, payload: bytes) -> M | None:
        """The validated message, or None (counted and logged as invalid)."""
        try:
            return self.model.from_json(payload)
        except (ValidationError, ValueError) as error:
            self._bus.counters.record_invalid(self.key_expr, error)
            return None

    def _push(self, payload: bytes, recv_ns: int) -> None:
        self._bus.counters.received[self.key_expr] += 1
        if self.eager:
            payload = self._decode(payload)
            if payload is None:
                return
        if not self.latest_mode and len(self._pending) == self._pending.maxlen:
            self._bus.counters.dropped[self.key_expr] += 1
        self._pending.append((payload, recv_ns))
        self._event.set()

    def _decode_pending(self) -> M | None:
        """Decode queued payloads (newest only in latest mode); None if none was valid."""
        while self._pending:
            payload, recv_ns = self._pending.popleft()
            message = payload if isinstance(payload, Message) else self._decode(payload)
            if message is None:
                continue
            self._last, self._last_recv_ns = message, recv_ns
            return message
        self._event.clear()
        return None

    async def get(self, timeout: float | None = None) -> M:
        """Wait for the next valid message; raises TimeoutError after ``timeout`` seconds."""
        async with asyncio.timeout(timeout):
            while not self.wake:  # nothing wakes us: look every 5 ms
                message = self.poll()
                if message is not None:
                    return message
                await asyncio.sleep(0.005)
            while True:
                message = self._decode_pending()
                if message is not None:
                    return message
                await self._event.wait()

    def drain(self) -> list[tuple[M, int]]:
        """Every valid message queued since the last call, oldest first, each with its receive
        time (ns, ``time.time_ns``); for ``wake=False, latest=False`` subscriptions."""
        if self.wake or self.latest_mode:
            raise ValueError(f"{self.key_expr}: drain() is for wake=False, latest=False")
        out = []
        while self._pending:
            message, recv_ns = self._pending.popleft()  # deque.popleft: atomic
            self._last, self._last_recv_ns = message, recv_ns
            out.append((message, recv_ns))
        return out

    def poll(self) -> M | None:
        """The next valid message if one has arrived, else None (never waits)."""
        if not self.wake and not self.latest_mode:
            return self._decode_pending()
        if not self.wake:
            if self._take_slot() is None or self._last_recv_ns == self._taken_recv_ns:
                return None
            self._taken_recv_ns = self._last_recv_ns
            return self._last
        return self._decode_pending()

    def _take_slot(self) -> M | None:
        slot = self._slot
        if slot is not None:
            self._last, self._last_recv_ns = slot
        return self._last

    def peek(self) -> M | None:
        """Newest valid message seen so far (decoding what has arrived), or None."""
        if not self.wake and not self.latest_mode:
            return self._pending[-1][0] if self._pending else self._last
        if not self.wake:
            return self._take_slot()
        if self.latest_mode:
            self._decode_pending()
        return self._last

    @property
    def last_recv_ns(self) -> int:
        """Receive time of :meth:`peek`'s message (0 if none)."""
        return self._last_recv_ns

    async def __aiter__(self) -> AsyncIterator[M]:
        while not self._closed:
            yield await self.get()

    def close(self) -> None:
        self._closed = True
        self._zsub.undeclare()


RawCallback = Callable[[str, bytes, int], None]


class Bus:
    """One zenoh session for one process, bridged into the running asyncio loop.

    Use as ``async with Bus(settings, service="ik_solver") as bus``; names passed to
    :meth:`publisher` and :meth:`subscribe` are registry names (``"head_tracker/pose"``),
    resolved for the configured rig.
    """

    def __init__(self, settings: BusSettings | None = None, service: str = "tool") -> None:
        self.settings = settings or BusSettings()
        check_rig(self.settings.rig)
        self.service = service
        self.counters = Counters()
        self._closables: list[Publisher | Subscription | object] = []
        self.session: zenoh.Session | None = None
        self.loop: asyncio.AbstractEventLoop | None = None

    async def __aenter__(self) -> Bus:
        self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> Bus:
        self.loop = asyncio.get_running_loop()
        self.session = zenoh.open(zenoh_config(self.settings))
        log.info(
            "event=bus_open service=%s rig=%s mode=%s zid=%s",
            self.service,
            self.settings.rig,
            self.settings.mode,
            self.session.zid(),
        )
        return self

    def key(self, name: str) -> str:
        return key(name, self.settings.rig)

    def publisher(self, name: str, model: type[M] | None = None) -> Publisher[M]:
        """Typed publisher for a registered key (``model`` defaults to the registry's)."""
        spec = REGISTRY.get(name)
        if spec is None:
            raise ValueError(f"unknown key {name!r}")
        # Small messages block rather than drop: a pose must not be lost behind a depth frame in
        # the transmit queue. Bulk frames drop: a late frame is worth less than the next one.
        bulk = issubclass(spec.model, _BULK_MODELS)
        pub = Publisher(self, self.key(name), model or spec.model, reliable=not bulk)
        self._closables.append(pub)
        return pub

    def subscribe(
        self,
        name: str,
        model: type[M] | None = None,
        *,
        latest: bool | None = None,
        maxsize: int = 1024,
        eager: bool = True,
        wake: bool = True,
    ) -> Subscription[M]:
        """Typed subscription to a registered key; streams keep the newest, commands queue.

        ``eager=False`` for a stream only looked at now and then (a calibrator grabbing
        frames): its samples are decoded only when taken. ``wake=False`` for a fast stream
        only read with ``peek()``: kept up to date on zenoh's thread, the loop never woken.
        """
        if name not in REGISTRY:
            raise ValueError(f"unknown key {name!r}")
        spec = REGISTRY[name]
        if latest is None:
            latest = spec.kind != "command"
        sub = Subscription(
            self, self.key(name), model or spec.model, latest, maxsize, eager, wake=wake
        )
        self._closables.append(sub)
        return sub

    def query_latest(self, name: str, model: type[M], timeout_s: float) -> M | None:
        """Ask a registered key's queryable for its current value (blocking: run it in a
        thread). None when nobody answers within ``timeout_s``; an invalid answer raises
        pydantic's ValidationError."""
        for reply in self.session.get(self.key(name), timeout=timeout_s):
            if reply.ok is not None:
                return model.from_json(reply.ok.payload.to_bytes())
        return None

    async def fetch_latest(self, name: str, model: type[M], timeout_s: float) -> M | None:
        """:meth:`query_latest` off the event loop; None (logged) when it fails for any reason,
        so a service can start before the one that serves the value."""
        try:
            return await asyncio.to_thread(self.query_latest, name, model, timeout_s)
        except Exception as error:  # noqa: BLE001 - nobody serving yet: the stream will tell
            log.info("event=query_failed key=%s error=%r", self.key(name), error)
            return None

    def subscribe_raw(self, key_expr: str, callback: RawCallback, in_loop: bool = True) -> object:
        """Raw samples on any key expression: ``callback(key, payload, recv_ns)``.

        ``in_loop=False`` calls back on zenoh's thread: the callback must only enqueue.
        """
        loop = self.loop

        def on_sample(sample: zenoh.Sample) -> None:
            args = (str(sample.key_expr), sample.payload.to_bytes(), time.time_ns())
            if in_loop:
                loop.call_soon_threadsafe(callback, *args)
            else:
                callback(*args)

        zsub = self.session.declare_subscriber(key_expr, on_sample)
        self._closables.append(zsub)
        return zsub

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        for item in reversed(self._closables):
            try:
                if isinstance(item, Publisher | Subscription):
                    item.close()
                else:
                    item.undeclare()
            except Exception:  # noqa: BLE001 - closing must go on
                pass
        self._closables.clear()
        if self.session is not None:
            self.session.close()
            self.session = None
            log.info("event=bus_closed service=%s", self.service)
