"""How a subscription keeps what zenoh hands it: one class per storage and wake-up.

zenoh-python calls subscriber callbacks on its own threads. A callback here checks the
payload's size (an oversized one is dropped unparsed), then decodes and checks it
(:class:`~tmsbot.services.bus_admission.Admission`: validation, stamp, publisher, order) and
keeps what passed: the newest message of a stream, a bounded queue of commands; it wakes the
event loop once per batch (``loop.call_soon_threadsafe``), or never (the unwoken
subscriptions, read by polling). Only :class:`LazyStream` decodes in the loop, when a message
is taken. :meth:`~tmsbot.services.bus.Bus.subscribe` picks the class.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import threading
import time
from collections.abc import AsyncIterator, Callable
from typing import TYPE_CHECKING, Generic

import zenoh

from tmsbot.services.bus_admission import Admission, M, source_of

if TYPE_CHECKING:
    from tmsbot.services.bus import Bus

log = logging.getLogger("tmsbot.bus")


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
        in this process (:class:`~tmsbot.services.bus_exchange.LocalExchange`)."""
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
