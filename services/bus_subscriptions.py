"""How a subscription keeps what zenoh hands it: one storage policy read through one wake mode.

zenoh-python calls subscriber callbacks on its own threads. A callback here checks the
payload's size (an oversized one is dropped unparsed), then decodes and checks it
(:class:`~tmsbot.services.bus_admission.Admission`: validation, stamp, publisher, order) and
keeps what passed (the storage: the newest message of a stream, a bounded queue of
commands); it wakes the event loop once per batch (``loop.call_soon_threadsafe``), or never
(the wake mode: polled subscriptions are read by polling). Only :class:`LazyNewest` decodes in
the loop, when a message is taken. :meth:`~tmsbot.services.bus.Bus.subscribe` picks the pair:

=========================================  ====================  ==========================
``subscribe(...)``                         storage               wake
=========================================  ====================  ==========================
a stream key (``latest``, the default)     :class:`Newest`       :class:`LoopWake`
a stream, ``eager=False``                  :class:`LazyNewest`   :class:`LoopWake`
a command key, or ``latest=False``         :class:`Queue`        :class:`LoopWake`
``wake=False``                             :class:`Slot`         :class:`Polled`
``wake=False, latest=False``               :class:`Queue`        :class:`Polled` (``drain()``)
``callback=``                              :class:`Handoff`      :class:`Unread`
=========================================  ====================  ==========================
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

from tmsbot.services.bus_admission import Admission, Counters, M, source_of

if TYPE_CHECKING:
    from tmsbot.services.bus import Bus

log = logging.getLogger("tmsbot.bus")


def _not_drained(key_expr: str) -> ValueError:
    return ValueError(f"{key_expr}: drain() is for wake=False, latest=False")


class Storage(Generic[M]):
    """What a subscription keeps of what arrives, and what its reader takes.

    :meth:`keep` runs on zenoh's thread (or a publisher's in this process) for every sample
    whose size passed; the readers run in the event loop. What waits is bounded everywhere:
    one message per stream, ``maxsize`` per queue.
    """

    def __init__(self, admission: Admission[M]) -> None:
        self.admission = admission
        #: The newest valid message taken (for the slot: seen) and its receive time (ns).
        self.last: M | None = None
        self.last_recv_ns = 0

    def keep(self, payload: bytes | M, source: str, recv_ns: int) -> bool:  # pragma: no cover
        """Admit and keep one sample: its bytes (zenoh), or a message object from a publisher
        in this process (:class:`~tmsbot.services.bus_exchange.LocalExchange`). True when
        something new waits to be taken (the wake mode then wakes the reader)."""
        raise NotImplementedError

    def take(self) -> M | None:  # pragma: no cover - the next message, if any
        raise NotImplementedError

    def pending(self) -> bool:  # pragma: no cover - something kept and not taken yet
        raise NotImplementedError

    def peek(self) -> M | None:
        """Newest valid message seen so far, or None."""
        return self.last

    def drain(self) -> list[tuple[M, int]]:
        raise _not_drained(self.admission.key_expr)


class Newest(Storage[M]):
    """A stream: every sample is admitted on arrival, on zenoh's thread (so every bad one is
    counted, and none takes the place of a good one), and only the newest valid message waits
    for the loop; an older one not taken yet is superseded. A depth frame decodes in
    ~0.05-0.3 ms."""

    def __init__(self, admission: Admission[M]) -> None:
        super().__init__(admission)
        self._lock = threading.Lock()
        #: (message, recv_ns) of the newest valid sample; for :class:`LazyNewest` the newest
        #: sample undecoded, (payload, source, recv_ns).
        self._newest: tuple | None = None

    def keep(self, payload: bytes | M, source: str, recv_ns: int) -> bool:
        message = self.admission.admit(payload, source, recv_ns)
        if message is None:
            return False
        with self._lock:
            self._newest = (message, recv_ns)
        return True

    def pending(self) -> bool:
        with self._lock:
            return self._newest is not None

    def _pop(self) -> tuple | None:
        with self._lock:
            newest, self._newest = self._newest, None
        return newest

    def take(self) -> M | None:
        newest = self._pop()
        if newest is None:
            return None
        self.last, self.last_recv_ns = newest
        return self.last

    def peek(self) -> M | None:
        self.take()
        return self.last


class LazyNewest(Newest[M]):
    """A stream only looked at now and then (a calibrator grabbing frames): only the newest
    sample is kept, undecoded (its size checked), and admitted when taken; older ones are
    superseded unparsed."""

    def keep(self, payload: bytes | M, source: str, recv_ns: int) -> bool:
        with self._lock:
            self._newest = (payload, source, recv_ns)
        return True

    def take(self) -> M | None:
        raw = self._pop()
        if raw is None:
            return None
        payload, source, recv_ns = raw
        message = self.admission.admit(payload, source, recv_ns)
        if message is not None:
            self.last, self.last_recv_ns = message, recv_ns
        return message


class Queue(Storage[M]):
    """Commands, or every set-point of a loop that drains them on its own clock: every sample
    admitted on arrival (zenoh's thread), every valid one queued in order with its receive
    time, at most ``maxsize`` (past that the oldest is dropped and counted, ``overflow``); bad
    input never takes a place in the queue."""

    def __init__(self, admission: Admission[M], counters: Counters, maxsize: int) -> None:
        super().__init__(admission)
        self._counters = counters
        self._lock = threading.Lock()
        self._queue: collections.deque[tuple[M, int]] = collections.deque(maxlen=maxsize)

    def keep(self, payload: bytes | M, source: str, recv_ns: int) -> bool:
        message = self.admission.admit(payload, source, recv_ns)
        if message is None:
            return False
        with self._lock:
            if len(self._queue) == self._queue.maxlen:  # the oldest is pushed out: counted
                self._counters.refuse(
                    self.admission.key_expr, "overflow", f"{self._queue.maxlen} queued"
                )
            self._queue.append((message, recv_ns))
        return True

    def pending(self) -> bool:
        with self._lock:
            return bool(self._queue)

    def take(self) -> M | None:
        with self._lock:
            if not self._queue:
                return None
            message, self.last_recv_ns = self._queue.popleft()
        self.last = message
        return message

    def peek(self) -> M | None:
        with self._lock:
            return self._queue[-1][0] if self._queue else self.last

    def drain(self) -> list[tuple[M, int]]:
        """Every valid message queued since the last call, oldest first, each with its receive
        time (ns, ``time.time_ns``)."""
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        if out:
            self.last, self.last_recv_ns = out[-1]
        return out


class Slot(Storage[M]):
    """A fast stream only read with :meth:`peek` (a 125 Hz robot state that a 30 Hz consumer
    looks up): each sample is admitted on zenoh's thread and kept as the newest in one
    assignment (no lock); the reader copies it into ``last`` when it looks. :meth:`take`
    gives each newest message once."""

    def __init__(self, admission: Admission[M]) -> None:
        super().__init__(admission)
        #: (message, recv_ns) of the newest valid sample, set on zenoh's thread.
        self._slot: tuple[M, int] | None = None
        self._taken_recv_ns = 0

    def keep(self, payload: bytes | M, source: str, recv_ns: int) -> bool:
        message = self.admission.admit(payload, source, recv_ns)
        if message is None:
            return False
        self._slot = (message, recv_ns)
        return True

    def pending(self) -> bool:
        slot = self._slot
        return slot is not None and slot[1] != self._taken_recv_ns

    def peek(self) -> M | None:
        slot = self._slot
        if slot is not None:
            self.last, self.last_recv_ns = slot
        return self.last

    def take(self) -> M | None:
        if self.peek() is None or self.last_recv_ns == self._taken_recv_ns:
            return None
        self._taken_recv_ns = self.last_recv_ns
        return self.last


class Handoff(Storage[M]):
    """Every valid sample handed to ``callback(message, recv_ns)`` as it is admitted, on
    zenoh's thread (the publisher's, from this process): for a relay whose hop must not wait
    for the event loop to wake, as the camera's. The callback must be quick and safe against
    the loop's own use of what it touches; an exception in it is logged and the sample is
    lost, never zenoh's thread. Only :meth:`peek`'s newest is kept; nothing waits to be read."""

    def __init__(self, admission: Admission[M], callback: Callable[[M, int], None]) -> None:
        super().__init__(admission)
        self._callback = callback

    def keep(self, payload: bytes | M, source: str, recv_ns: int) -> bool:
        message = self.admission.admit(payload, source, recv_ns)
        if message is None:
            return False
        self.last, self.last_recv_ns = message, recv_ns
        try:
            self._callback(message, recv_ns)
        except Exception:  # noqa: BLE001 - zenoh's thread must go on
            log.exception("event=callback_error key=%s", self.admission.key_expr)
        return False

    def pending(self) -> bool:
        return False

    def take(self) -> M | None:
        return None


class LoopWake:
    """Wakes the event loop once per batch of arrivals (``loop.call_soon_threadsafe``), not
    once per sample: a flood must not fill the loop's own unbounded callback queue."""

    polled = False

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._lock = threading.Lock()
        self._scheduled = False
        self._event = asyncio.Event()
        self._loop = loop

    def arrived(self) -> None:
        """zenoh thread, after storing an arrival: wake the loop (once)."""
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

    async def get(self, storage: Storage[M], timeout: float | None) -> M:
        async with asyncio.timeout(timeout):
            while True:
                message = storage.take()
                if message is not None:
                    return message
                self._event.clear()
                await self._event.wait()

    async def wait(self, storage: Storage[M], timeout: float) -> bool:
        if storage.pending():
            return True
        self._event.clear()
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout):
                await self._event.wait()
        return storage.pending()


class Polled:
    """Never wakes the event loop: the reader looks (``peek``, ``drain``) on its own clock, and
    :meth:`get` polls every 5 ms. Waking the loop for a 125 Hz robot state cost the ik-solver
    and the compensator a third of their CPU time, and the head tracker time mid-frame."""

    polled = True

    def arrived(self) -> None:
        pass

    async def get(self, storage: Storage[M], timeout: float | None) -> M:
        async with asyncio.timeout(timeout):
            while (message := storage.take()) is None:
                await asyncio.sleep(0.005)
            return message

    async def wait(self, storage: Storage[M], timeout: float) -> bool:
        raise TypeError(f"{storage.admission.key_expr}: wait() is for a woken subscription")


class Unread:
    """A callback subscription's: every message went to the callback, nothing is read."""

    polled = False

    def arrived(self) -> None:
        pass

    async def get(self, storage: Storage[M], timeout: float | None) -> M:
        raise TypeError(
            f"{storage.admission.key_expr}: a callback subscription is not read with get()"
        )

    async def wait(self, storage: Storage[M], timeout: float) -> bool:
        raise TypeError(f"{storage.admission.key_expr}: wait() is for a woken subscription")


class Subscription(Generic[M]):
    """Typed subscription to one key: a :class:`Storage` read through a wake mode
    (:class:`LoopWake`, :class:`Polled` or :class:`Unread`).

    Every sample goes through the key's :class:`~tmsbot.services.bus_admission.Admission`: its
    size on zenoh's thread (an oversized payload is never copied), then validation, stamp and
    order checks, on zenoh's thread too (in the loop, when taken, for :class:`LazyNewest`).
    What waits is bounded everywhere: one message per stream, ``maxsize`` per queue (past it
    the oldest is dropped and counted, ``overflow``).

    Readers: ``await get()`` (next valid message), :meth:`poll` (never waits), :meth:`peek`
    (newest valid seen), :meth:`wait` (woken ones), :meth:`drain` (polled queues),
    ``async for``.
    """

    def __init__(
        self,
        bus: Bus,
        key_expr: str,
        admission: Admission[M],
        storage: Storage[M],
        wake: LoopWake | Polled | Unread,
    ) -> None:
        self.key_expr = key_expr
        self.model = admission.model
        self.admission = admission
        self._bus = bus
        self._storage = storage
        self._wake = wake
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

    def _arrived(self, payload: bytes | M, source: str, recv_ns: int) -> None:
        """Admit and keep one sample: its bytes (zenoh), or a message object from a publisher
        in this process (:class:`~tmsbot.services.bus_exchange.LocalExchange`)."""
        if self._storage.keep(payload, source, recv_ns):
            self._wake.arrived()

    def poll(self) -> M | None:
        """The next valid message if one has arrived, else None (never waits)."""
        return self._storage.take()

    def peek(self) -> M | None:
        """Newest valid message seen so far, or None."""
        return self._storage.peek()

    def drain(self) -> list[tuple[M, int]]:
        """Every valid message queued since the last call, oldest first, each with its receive
        time (ns, ``time.time_ns``): for a loop that drains them on its own clock (a simulated
        controller that must see each set-point at the time it arrived, even when it ran
        late); ``wake=False, latest=False`` only."""
        if not self._wake.polled:
            raise _not_drained(self.key_expr)
        return self._storage.drain()

    async def get(self, timeout: float | None = None) -> M:
        """Wait for the next valid message; raises TimeoutError after ``timeout`` seconds."""
        return await self._wake.get(self._storage, timeout)

    async def wait(self, timeout: float) -> bool:
        """Wait at most ``timeout`` s for an arrival, without taking it: True when one waits
        (a loop that runs on a period and also on arrivals, as the robot driver's)."""
        return await self._wake.wait(self._storage, timeout)

    @property
    def last_recv_ns(self) -> int:
        """Receive time of :meth:`peek`'s message (0 if none)."""
        return self._storage.last_recv_ns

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
