"""The bus runtime: a zenoh session bridged into asyncio, with typed publish and subscribe.

Its parts live beside it: how a process joins (``bus_config.py``: settings, zenoh config),
what a message must pass (``bus_admission.py``: admission, refusal counts), how a
subscription keeps what arrives (``bus_subscriptions.py``) and several services sharing one
session in one process (``bus_exchange.py``).

Every bus declares a liveliness token for its session (``tmsbot/<rig>/<chunk>/alive/<zid>``)
and follows everybody's (:class:`~tmsbot.services.publisher_lock.LiveSessions`): a key with one
producer is taken from one publisher session at a time
(:class:`~tmsbot.services.publisher_lock.PublisherLock`).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import re
import threading
import time
from collections.abc import Callable
from typing import Generic

import zenoh

from tmsbot.schemas.base import Header, now_ns
from tmsbot.schemas.keys import REGISTRY, check_rig, key, spec_for_key
from tmsbot.schemas.sensors import DepthFrame, InfraredFrame, PointCloud
from tmsbot.services.bus_admission import ANONYMOUS, Admission, Counters, M, source_of
from tmsbot.services.bus_config import BusSettings, zenoh_config
from tmsbot.services.bus_exchange import LocalExchange
from tmsbot.services.bus_subscriptions import (
    Handoff,
    LazyNewest,
    LoopWake,
    Newest,
    Polled,
    Queue,
    Slot,
    Subscription,
    Unread,
)
from tmsbot.services.publisher_lock import LiveSessions, token_expr, token_key

log = logging.getLogger("tmsbot.bus")

_BULK_MODELS = (DepthFrame, InfraredFrame, PointCloud)


class Publisher(Generic[M]):
    """Typed publisher for one key: stamps ``sent_ns`` and numbers headers."""

    def __init__(self, bus: Bus, key_expr: str, model: type[M], reliable: bool) -> None:
        self.key_expr = key_expr
        self.model = model
        self._bus = bus
        self._seq = 0
        self._sn = 0
        self._exchange = bus.exchange
        # In a composed process, subscribers here get the object (LocalExchange); zenoh only
        # carries the message to other processes.
        self._zpub = bus.session.declare_publisher(
            key_expr,
            congestion_control=zenoh.CongestionControl.BLOCK
            if reliable
            else zenoh.CongestionControl.DROP,
            express=True,
            allowed_destination=None if self._exchange is None else zenoh.Locality.REMOTE,
        )
        self._source = f"local:{self._zpub.id}"

    def header(self, stamp_ns: int, frame_id: str, source_stamp_ns: int = 0) -> Header:
        """A header with this publisher's next sequence number."""
        header = Header(
            stamp_ns=stamp_ns, seq=self._seq, frame_id=frame_id, source_stamp_ns=source_stamp_ns
        )
        self._seq += 1
        return header

    def put(self, message: M) -> None:
        """Publish ``message`` (its header's ``sent_ns`` is set to now), with this publisher's
        zenoh source info, so subscribers check the order of its messages apart from others'."""
        header = getattr(message, "header", None)
        if isinstance(header, Header):
            header.sent_ns = now_ns()
        self._sn += 1
        if self._exchange is not None:
            self._exchange.deliver(self.key_expr, message, self._source)
            if not self._zpub.matching_status.matching:  # nobody in another process
                self._bus.counters.count(self._bus.counters.published, self.key_expr)
                return
        self._zpub.put(message.to_json(), source_info=zenoh.SourceInfo(self._zpub.id, self._sn))
        self._bus.counters.count(self._bus.counters.published, self.key_expr)

    def put_raw(self, payload: bytes) -> None:
        """Publish bytes as they are, without source info, as a plain zenoh client would
        (fault injection): subscribers order such samples as one anonymous publisher."""
        self._zpub.put(payload)
        self._bus.counters.count(self._bus.counters.published, self.key_expr)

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


RawCallback = Callable[[str, bytes, int], None]


class Bus:
    """One zenoh session for one process, bridged into the running asyncio loop.

    Use as ``async with Bus(settings, service="ik_solver") as bus``; names passed to
    :meth:`publisher` and :meth:`subscribe` are registry names (``"head_tracker/pose"``),
    resolved for the configured rig.
    """

    def __init__(
        self,
        settings: BusSettings | None = None,
        service: str = "tool",
        exchange: LocalExchange | None = None,
    ) -> None:
        self.settings = settings or BusSettings()
        check_rig(self.settings.rig)
        self.service = service
        #: shared with the other services of a composed process (None: a process of its own)
        self.exchange = exchange
        self.counters = Counters()
        #: The liveliness tokens of every session on this rig, as heard (the publisher locks').
        self.sessions = LiveSessions()
        self._liveliness_listeners: list[Callable[[str, bool, int], None]] = []
        self._liveliness_lock = threading.Lock()
        self._closables: list[Publisher | Subscription | object] = []
        self.session: zenoh.Session | None = None
        self.loop: asyncio.AbstractEventLoop | None = None

    @property
    def chunk(self) -> str:
        """This process's producer chunk in its liveliness token (``head_tracker``): its bus
        user's on the secured bus (the access control lets a user declare only its own)."""
        name = self.settings.user or self.service
        return re.sub(r"[^a-z0-9_]", "_", name.lower().replace("-", "_")) or "tool"

    async def __aenter__(self) -> Bus:
        self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> Bus:
        self.loop = asyncio.get_running_loop()
        self.session = (
            zenoh.open(zenoh_config(self.settings))
            if self.exchange is None
            else self.exchange.open()
        )
        log.info(
            "event=bus_open service=%s rig=%s mode=%s zid=%s",
            self.service,
            self.settings.rig,
            self.settings.mode,
            self.session.zid(),
        )
        self._declare_liveliness()
        return self

    def _declare_liveliness(self) -> None:
        """This session's token, and a subscriber to everybody's (the ones already there
        first: ``history``)."""
        liveliness = self.session.liveliness()
        rig, zid = self.settings.rig, str(self.session.zid())
        self._closables.append(liveliness.declare_token(token_key(rig, self.chunk, zid)))

        def on_token(sample: zenoh.Sample) -> None:
            key_expr, alive = str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT
            with self._liveliness_lock:
                if self.sessions.token(key_expr, alive) is None:
                    return
                recv_ns = time.time_ns()
                for listener in self._liveliness_listeners:
                    try:
                        listener(key_expr, alive, recv_ns)
                    except Exception:  # noqa: BLE001 - zenoh's thread must go on
                        log.exception("event=liveliness_listener_error key=%s", key_expr)

        self._closables.append(
            liveliness.declare_subscriber(token_expr(rig), on_token, history=True)
        )

    def key(self, name: str) -> str:
        return key(name, self.settings.rig)

    def add_liveliness_listener(self, listener: Callable[[str, bool, int], None]) -> None:
        """Call ``listener(token_key, alive, recv_ns)`` on zenoh's thread for every token
        change from now on, after once for each token alive now (the recorder writes them
        down). It must be quick and never call zenoh."""
        with self._liveliness_lock:
            now = time.time_ns()
            for token in self.sessions.live_tokens():
                listener(token, True, now)
            self._liveliness_listeners.append(listener)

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
        callback: Callable[[M, int], None] | None = None,
    ) -> Subscription[M]:
        """Typed subscription to a registered key; streams keep the newest, commands queue.

        The flags pick what is kept and how the reader wakes
        (``services/bus_subscriptions.py``): streams (``latest``, the default for stream keys)
        keep the newest (:class:`Newest`), or with ``eager=False`` (a stream only looked at
        now and then) the newest undecoded, decoded only when taken (:class:`LazyNewest`);
        commands queue (:class:`Queue`, at most ``maxsize`` waiting); each wakes the loop
        (:class:`LoopWake`). ``wake=False`` for a fast stream only read with ``peek()``,
        admitted on zenoh's thread and never waking the loop (:class:`Polled`): the newest in
        one assignment (:class:`Slot`), or with ``latest=False`` a queue read with
        ``drain()``. ``callback``: every valid sample handed to ``callback(message, recv_ns)``
        on zenoh's thread (:class:`Handoff`, never read: :class:`Unread`; the other flags do
        not apply).
        """
        if name not in REGISTRY:
            raise ValueError(f"unknown key {name!r}")
        spec = REGISTRY[name]
        if latest is None:
            latest = spec.kind != "command"
        key_expr = self.key(name)
        admission = Admission(
            key_expr, model or spec.model, spec, self.settings, self.counters, self.sessions
        )
        if callback is not None:
            storage, waker = Handoff(admission, callback), Unread()
        elif not wake:
            storage = Slot(admission) if latest else Queue(admission, self.counters, maxsize)
            waker = Polled()
        else:
            if not latest:
                storage = Queue(admission, self.counters, maxsize)
            elif eager:
                storage = Newest(admission)
            else:
                storage = LazyNewest(admission)
            waker = LoopWake(self.loop)
        sub = Subscription(self, key_expr, admission, storage, waker)
        self._closables.append(sub)
        return sub

    def query_latest(self, name: str, model: type[M], timeout_s: float) -> M | None:
        """Ask a registered key's queryable for its current value (blocking: run it in a
        thread). None when nobody answers within ``timeout_s`` or the answer is refused
        (oversized, invalid, stamped in the future or too old: counted as on a subscription;
        no order check, an answer is a copy of the current value)."""
        key_expr = self.key(name)
        spec = dataclasses.replace(REGISTRY[name], kind="command")  # no order check
        admission = Admission(key_expr, model, spec, self.settings, self.counters)
        for reply in self.session.get(key_expr, timeout=timeout_s):
            if reply.ok is not None and admission.size_ok(len(reply.ok.payload)):
                return admission.admit(reply.ok.payload.to_bytes(), ANONYMOUS, time.time_ns())
        return None

    async def fetch_latest(self, name: str, model: type[M], timeout_s: float) -> M | None:
        """:meth:`query_latest` off the event loop; None (logged) when it fails for any reason,
        so a service can start before the one that serves the value."""
        try:
            return await asyncio.to_thread(self.query_latest, name, model, timeout_s)
        except Exception as error:  # noqa: BLE001 - nobody serving yet: the stream will tell
            log.info("event=query_failed key=%s error=%r", self.key(name), error)
            return None

    def subscribe_raw(
        self,
        key_expr: str,
        callback: RawCallback,
        in_loop: bool = True,
        with_source: bool = False,
    ) -> object:
        """Raw samples on any key expression: ``callback(key, payload, recv_ns)``, or with
        ``with_source`` ``callback(key, payload, recv_ns, source)``: the publisher the sample
        says it comes from (:func:`source_of`: zenoh's source id, or :data:`ANONYMOUS`).

        ``in_loop=False`` calls back on zenoh's thread: the callback must only enqueue. A
        payload larger than its registered key allows is dropped unparsed and counted
        (``oversized``); unregistered keys are passed on whatever their size.
        """
        loop = self.loop
        counters = self.counters

        def on_sample(sample: zenoh.Sample) -> None:
            sample_key = str(sample.key_expr)
            spec = spec_for_key(sample_key)
            size = len(sample.payload)
            if spec is not None and size > spec.max_payload_bytes:
                counters.refuse(sample_key, "oversized", f"{size} bytes > {spec.max_payload_bytes}")
                return
            args = (sample_key, sample.payload.to_bytes(), time.time_ns())
            if with_source:
                args += (source_of(sample),)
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
            if self.exchange is None:
                self.session.close()
            else:
                self.exchange.release()
            self.session = None
            log.info("event=bus_closed service=%s", self.service)
