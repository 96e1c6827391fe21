"""The bus runtime: a zenoh session bridged into asyncio, with typed publish and subscribe.

zenoh-python calls subscriber callbacks on its own threads. A callback here checks the
payload's size (an oversized one is dropped unparsed), then decodes and checks it
(:class:`Admission`: validation, stamp, publisher, order) and keeps what passed: the newest
message of a stream, a bounded queue of commands; it wakes the event loop once per batch
(``loop.call_soon_threadsafe``), or never (the unwoken subscriptions, read by polling). Only
:class:`LazyStream` decodes in the loop, when a message is taken. A refused message is counted
by key and kind of refusal, logged once per key and kind, and dropped; the service runtime
turns the counts into safety events (``services/service.py``).

Every bus declares a liveliness token for its session (``tmsbot/<rig>/<chunk>/alive/<zid>``)
and follows everybody's (:class:`~tmsbot.services.publisher_lock.LiveSessions`): a key with one
producer is taken from one publisher session at a time (:class:`PublisherLock`).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import logging
import re
import threading
import time
from collections.abc import AsyncIterator, Callable
from typing import Generic

import zenoh

from tmsbot.schemas.base import Header, Message, now_ns
from tmsbot.schemas.keys import REGISTRY, check_rig, key, spec_for_key
from tmsbot.schemas.sensors import DepthFrame, InfraredFrame, PointCloud
from tmsbot.services.bus_admission import ANONYMOUS, Admission, Counters, M, source_of
from tmsbot.services.bus_config import BusSettings, zenoh_config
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


class Subscription(Generic[M]):
    """Typed subscription to one key; how samples are kept is up to the subclass.

    Every sample goes through the key's :class:`Admission`: its size on zenoh's thread (an
    oversized payload is never copied), then validation, stamp and order checks, on zenoh's
    thread too (in the loop, when taken, for :class:`LazyStream`). What waits is bounded
    everywhere: one message per stream, ``maxsize`` per queue (past it the oldest is dropped
    and counted, ``overflow``).

    Readers: ``await get()`` (next valid message), :meth:`poll` (never waits), :meth:`peek`
    (newest valid seen), :meth:`drain` (unwoken queues), ``async for``.
    """

    def __init__(self, bus: Bus, key_expr: str, admission: Admission[M]) -> None:
        self.key_expr = key_expr
        self.model = admission.model
        self.admission = admission
        self._bus = bus
        self._last: M | None = None
        self._last_recv_ns = 0
        self._closed = False
        local = bus.exchange is not None
        self._zsub = bus.session.declare_subscriber(
            key_expr, self._on_sample, allowed_origin=zenoh.Locality.REMOTE if local else None
        )
        if local:
            bus.exchange.add(key_expr, self)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # zenoh thread: size first (unparsed, uncopied), then hand over.
        counters = self._bus.counters
        counters.count(counters.received, self.key_expr)
        if not self.admission.size_ok(len(sample.payload)):
            return
        self._arrived(sample.payload.to_bytes(), source_of(sample), time.time_ns())

    def _enqueue(self, queue: collections.deque, item: tuple[M, int]) -> None:
        """Append to a bounded queue; the oldest entry it pushes out is counted (``overflow``)."""
        if len(queue) == queue.maxlen:
            self._bus.counters.refuse(self.key_expr, "overflow", f"{queue.maxlen} queued")
        queue.append(item)  # deque.append: atomic

    def _arrived(self, payload: bytes | M, source: str, recv_ns: int) -> None:  # pragma: no cover
        """Admit and keep one sample: its bytes (zenoh), or a message object from a publisher
        in this process (:class:`LocalExchange`)."""
        raise NotImplementedError

    def _take(self) -> M | None:  # pragma: no cover - the next message, if any
        raise NotImplementedError

    def poll(self) -> M | None:
        """The next valid message if one has arrived, else None (never waits)."""
        return self._take()

    def peek(self) -> M | None:
        """Newest valid message seen so far, or None."""
        return self._last

    def drain(self) -> list[tuple[M, int]]:
        raise ValueError(f"{self.key_expr}: drain() is for wake=False, latest=False")

    async def get(self, timeout: float | None = None) -> M:
        """Wait for the next valid message; raises TimeoutError after ``timeout`` seconds."""
        raise NotImplementedError  # pragma: no cover

    @property
    def last_recv_ns(self) -> int:
        """Receive time of :meth:`peek`'s message (0 if none)."""
        return self._last_recv_ns

    async def __aiter__(self) -> AsyncIterator[M]:
        while not self._closed:
            yield await self.get()
            # get() returns a waiting message without awaiting anything: while messages come
            # faster than they are handled, a loop over them would never let the service's
            # other tasks (its heartbeat, its requests) run; the head tracker's went silent
            # for over 20 s behind the calibration board.
            await asyncio.sleep(0)

    def close(self) -> None:
        self._closed = True
        if self._bus.exchange is not None:
            self._bus.exchange.remove(self.key_expr, self)
        self._zsub.undeclare()


class _Woken(Subscription[M]):
    """Wakes the event loop once per batch of arrivals (``loop.call_soon_threadsafe``), not
    once per sample: a flood must not fill the loop's own unbounded callback queue."""

    def __init__(self, bus: Bus, key_expr: str, admission: Admission[M]) -> None:
        self._lock = threading.Lock()
        self._scheduled = False
        self._event = asyncio.Event()
        self._loop = bus.loop
        super().__init__(bus, key_expr, admission)

    def _notify(self) -> None:
        """zenoh thread, after storing an arrival under the lock: wake the loop (once)."""
        with self._lock:
            if self._scheduled:
                return
            self._scheduled = True
        # A late sample after the loop closed: nobody is left to read it.
        with contextlib.suppress(RuntimeError):
            self._loop.call_soon_threadsafe(self._woken)

    def _woken(self) -> None:
        with self._lock:
            self._scheduled = False
        self._event.set()

    async def get(self, timeout: float | None = None) -> M:
        async with asyncio.timeout(timeout):
            while True:
                message = self._take()
                if message is not None:
                    return message
                self._event.clear()
                await self._event.wait()

    def _pending(self) -> bool:  # pragma: no cover - under the lock: something not taken yet
        raise NotImplementedError

    async def wait(self, timeout: float) -> bool:
        """Wait at most ``timeout`` s for an arrival, without taking it: True when one waits
        (a loop that runs on a period and also on arrivals, as the robot driver's)."""
        with self._lock:
            if self._pending():
                return True
        self._event.clear()
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout):
                await self._event.wait()
        with self._lock:
            return self._pending()


class NewestStream(_Woken[M]):
    """A stream: every sample is admitted on arrival, on zenoh's thread (so every bad one is
    counted, and none takes the place of a good one), and only the newest valid message waits
    for the loop; an older one not taken yet is superseded. A depth frame decodes in
    ~0.05-0.3 ms."""

    def __init__(self, bus: Bus, key_expr: str, admission: Admission[M]) -> None:
        self._newest: tuple[M, int] | None = None
        super().__init__(bus, key_expr, admission)

    def _arrived(self, payload: bytes, source: str, recv_ns: int) -> None:
        message = self.admission.admit(payload, source, recv_ns)
        if message is None:
            return
        with self._lock:
            self._newest = (message, recv_ns)
        self._notify()

    def _pending(self) -> bool:
        return self._newest is not None

    def _take(self) -> M | None:
        with self._lock:
            newest, self._newest = self._newest, None
        if newest is None:
            return None
        self._last, self._last_recv_ns = newest
        return self._last

    def peek(self) -> M | None:
        self._take()
        return self._last


class LazyStream(_Woken[M]):
    """A stream only looked at now and then (a calibrator grabbing frames): only the newest
    sample is kept, undecoded (its size checked), and admitted when taken; older ones are
    superseded unparsed."""

    def __init__(self, bus: Bus, key_expr: str, admission: Admission[M]) -> None:
        self._newest_raw: tuple[bytes, str, int] | None = None
        super().__init__(bus, key_expr, admission)

    def _arrived(self, payload: bytes, source: str, recv_ns: int) -> None:
        with self._lock:
            self._newest_raw = (payload, source, recv_ns)
        self._notify()

    def _pending(self) -> bool:
        return self._newest_raw is not None

    def _take(self) -> M | None:
        with self._lock:
            raw, self._newest_raw = self._newest_raw, None
        if raw is None:
            return None
        payload, source, recv_ns = raw
        message = self.admission.admit(payload, source, recv_ns)
        if message is not None:
            self._last, self._last_recv_ns = message, recv_ns
        return message

    def peek(self) -> M | None:
        self._take()
        return self._last


class CommandQueue(_Woken[M]):
    """Commands: every sample admitted on arrival (zenoh's thread), every valid one queued in
    order, at most ``maxsize`` (past that the oldest is dropped and counted, ``overflow``);
    bad input never takes a place in the queue."""

    def __init__(self, bus: Bus, key_expr: str, admission: Admission[M], maxsize: int) -> None:
        self._queue: collections.deque[tuple[M, int]] = collections.deque(maxlen=maxsize)
        super().__init__(bus, key_expr, admission)

    def _arrived(self, payload: bytes, source: str, recv_ns: int) -> None:
        message = self.admission.admit(payload, source, recv_ns)
        if message is None:
            return
        with self._lock:
            self._enqueue(self._queue, (message, recv_ns))
        self._notify()

    def _pending(self) -> bool:
        return bool(self._queue)

    def _take(self) -> M | None:
        with self._lock:
            if not self._queue:
                return None
            message, self._last_recv_ns = self._queue.popleft()
        self._last = message
        return message

    def peek(self) -> M | None:
        with self._lock:
            return self._queue[-1][0] if self._queue else self._last


class CallbackStream(Subscription[M]):
    """Every valid sample handed to ``callback(message, recv_ns)`` as it is admitted, on
    zenoh's thread (the publisher's, from this process): for a relay whose hop must not wait
    for the event loop to wake, as the camera's. The callback must be quick and safe against
    the loop's own use of what it touches; an exception in it is logged and the sample is
    lost, never zenoh's thread. Only :meth:`peek`'s newest is kept; nothing waits to be read."""

    def __init__(
        self,
        bus: Bus,
        key_expr: str,
        admission: Admission[M],
        callback: Callable[[M, int], None],
    ) -> None:
        self._callback = callback
        super().__init__(bus, key_expr, admission)

    def _arrived(self, payload: bytes | M, source: str, recv_ns: int) -> None:
        message = self.admission.admit(payload, source, recv_ns)
        if message is None:
            return
        self._last, self._last_recv_ns = message, recv_ns
        try:
            self._callback(message, recv_ns)
        except Exception:  # noqa: BLE001 - zenoh's thread must go on
            log.exception("event=callback_error key=%s", self.key_expr)

    def _take(self) -> M | None:
        return None

    async def get(self, timeout: float | None = None) -> M:
        raise TypeError(f"{self.key_expr}: a callback subscription is not read with get()")


class UnwokenStream(Subscription[M]):
    """A fast stream only read with :meth:`peek` (a 125 Hz robot state that a 30 Hz consumer
    looks up): each sample is admitted on zenoh's thread and kept as the newest, without
    waking the event loop. Waking it 125 times a second cost the ik-solver and the
    compensator a third of their CPU time, and the head tracker time mid-frame. :meth:`get`
    polls every 5 ms."""

    def __init__(self, bus: Bus, key_expr: str, admission: Admission[M]) -> None:
        #: (message, recv_ns) of the newest valid sample, set on zenoh's thread in one
        #: assignment; the loop copies it into _last when it reads.
        self._slot: tuple[M, int] | None = None
        self._taken_recv_ns = 0
        super().__init__(bus, key_expr, admission)

    def _arrived(self, payload: bytes, source: str, recv_ns: int) -> None:
        message = self.admission.admit(payload, source, recv_ns)
        if message is not None:
            self._slot = (message, recv_ns)

    def peek(self) -> M | None:
        slot = self._slot
        if slot is not None:
            self._last, self._last_recv_ns = slot
        return self._last

    def _take(self) -> M | None:
        if self.peek() is None or self._last_recv_ns == self._taken_recv_ns:
            return None
        self._taken_recv_ns = self._last_recv_ns
        return self._last

    async def get(self, timeout: float | None = None) -> M:
        async with asyncio.timeout(timeout):
            while (message := self._take()) is None:
                await asyncio.sleep(0.005)
            return message


class UnwokenQueue(UnwokenStream[M]):
    """Every valid sample queued on zenoh's thread with its receive time, at most ``maxsize``
    (past that the oldest is dropped, counted), for a loop that drains them on its own clock
    (:meth:`drain`): a simulated controller that must see each set-point at the time it
    arrived, even when it ran late."""

    def __init__(self, bus: Bus, key_expr: str, admission: Admission[M], maxsize: int) -> None:
        self._pending: collections.deque[tuple[M, int]] = collections.deque(maxlen=maxsize)
        super().__init__(bus, key_expr, admission)

    def _arrived(self, payload: bytes, source: str, recv_ns: int) -> None:
        message = self.admission.admit(payload, source, recv_ns)
        if message is None:
            return
        self._enqueue(self._pending, (message, recv_ns))

    def drain(self) -> list[tuple[M, int]]:
        """Every valid message queued since the last call, oldest first, each with its receive
        time (ns, ``time.time_ns``)."""
        out = []
        while self._pending:
            message, recv_ns = self._pending.popleft()  # deque.popleft: atomic
            self._last, self._last_recv_ns = message, recv_ns
            out.append((message, recv_ns))
        return out

    def _take(self) -> M | None:
        if not self._pending:
            return None
        message, self._last_recv_ns = self._pending.popleft()
        self._last = message
        return message

    def peek(self) -> M | None:
        return self._pending[-1][0] if self._pending else self._last


RawCallback = Callable[[str, bytes, int], None]


class LocalExchange:
    """Several services in one process (``tmsbot run a b c``): one zenoh session, and
    messages between them handed over as objects, as ROS 2 component containers do.

    A publisher of a composed service gives each message to this process's typed
    subscriptions of its key (:meth:`deliver`: no encoding, no decoding, no router hop; the
    stamp and order checks still run) and puts it on zenoh only when another process
    subscribes, with zenoh's ``allowed_destination=REMOTE``; the subscriptions take only
    other processes' samples from zenoh (``allowed_origin=REMOTE``), so nothing arrives twice.
    Raw subscriptions (recorder, view, list/echo) see only other processes' samples: such
    tools run in their own process.
    """

    def __init__(self, settings: BusSettings) -> None:
        self.settings = settings
        self.session: zenoh.Session | None = None
        self._subscriptions: dict[str, list[Subscription]] = collections.defaultdict(list)
        self._users = 0

    def open(self) -> zenoh.Session:
        """The shared session (opened by the first bus that needs it)."""
        if self.session is None:
            self.session = zenoh.open(zenoh_config(self.settings))
        self._users += 1
        return self.session

    def release(self) -> None:
        """One bus is done with the session; the last one closes it."""
        self._users -= 1
        if self._users <= 0 and self.session is not None:
            self.session.close()
            self.session = None

    def add(self, key_expr: str, subscription: Subscription) -> None:
        self._subscriptions[key_expr].append(subscription)

    def remove(self, key_expr: str, subscription: Subscription) -> None:
        with contextlib.suppress(ValueError):
            self._subscriptions[key_expr].remove(subscription)

    def deliver(self, key_expr: str, message: Message, source: str) -> None:
        """Hand ``message`` to every subscription of ``key_expr`` in this process."""
        subscriptions = self._subscriptions.get(key_expr)
        if not subscriptions:
            return
        recv_ns = time.time_ns()
        for subscription in tuple(subscriptions):
            counters = subscription._bus.counters
            counters.count(counters.received, key_expr)
            subscription._arrived(message, source, recv_ns)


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

        The flags pick the class: streams (``latest``, the default for stream keys)
        :class:`NewestStream`, or :class:`LazyStream` with ``eager=False`` (a stream only
        looked at now and then: decoded only when taken); commands :class:`CommandQueue`
        (at most ``maxsize`` waiting). ``wake=False`` for a fast stream only read with
        ``peek()``, admitted on zenoh's thread and never waking the loop:
        :class:`UnwokenStream`, or :class:`UnwokenQueue` with ``latest=False`` (``drain()``).
        ``callback``: every valid sample handed to ``callback(message, recv_ns)`` on zenoh's
        thread (:class:`CallbackStream`; the other flags do not apply).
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
            sub = CallbackStream(self, key_expr, admission, callback)
        elif not wake:
            sub = (
                UnwokenStream(self, key_expr, admission)
                if latest
                else UnwokenQueue(self, key_expr, admission, maxsize)
            )
        elif not latest:
            sub = CommandQueue(self, key_expr, admission, maxsize)
        elif eager:
            sub = NewestStream(self, key_expr, admission)
        else:
            sub = LazyStream(self, key_expr, admission)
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
