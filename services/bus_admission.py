"""What a message must pass before a subscriber takes it, and the counts of what was refused.

Checked per sample (:class:`Admission`: size, validation, stamp, publisher, order); a refused
message is counted by key and kind of refusal, logged once per key and kind, and dropped
(:class:`Counters`); the service runtime turns the counts into safety events
(``services/service.py``).
"""

from __future__ import annotations

import collections
import logging
import threading
from collections.abc import Callable
from typing import Generic, Literal, TypeVar

import zenoh
from pydantic import ValidationError

from tmsbot.schemas.base import Header, Message
from tmsbot.schemas.keys import SMALL_PAYLOAD_BYTES, KeySpec
from tmsbot.services.bus_config import BusSettings
from tmsbot.services.publisher_lock import LiveSessions, PublisherLock, session_of

log = logging.getLogger("tmsbot.bus")

M = TypeVar("M", bound=Message)

#: Why the bus refused a message (the ``kind`` of :class:`Counters`' ``refused``).
Refusal = Literal[
    "invalid", "oversized", "stale", "future", "replayed", "overflow", "second_publisher"
]
#: Samples published without zenoh source info (a plain zenoh client, ``put_raw``, playback)
#: are ordered as one publisher of this name.
ANONYMOUS = "anonymous"
#: Publishers remembered per subscription for the order check (the least recently heard one
#: is forgotten first), so forged source ids cannot grow the table without bound.
MAX_SOURCES = 64


class Counters:
    """Per-key message counts, the figures a heartbeat reports.

    Updated from zenoh's threads (sizes, unwoken subscriptions) and from the event loop alike:
    every update and every :meth:`snapshot` holds one lock, so no count is lost between them.
    """

    def __init__(self) -> None:
        self.received: collections.Counter[str] = collections.Counter()
        self.published: collections.Counter[str] = collections.Counter()
        #: Failed validation (also in ``refused[key]["invalid"]``).
        self.invalid: collections.Counter[str] = collections.Counter()
        #: Dropped from a full queue (also in ``refused[key]["overflow"]``).
        self.dropped: collections.Counter[str] = collections.Counter()
        #: key -> kind of refusal -> count.
        self.refused: dict[str, collections.Counter[str]] = {}
        self._lock = threading.Lock()
        self._logged: set[tuple[str, str]] = set()

    def count(self, counter: collections.Counter[str], key_expr: str, n: int = 1) -> None:
        """Add ``n`` to ``counter[key_expr]`` (``received`` or ``published``), thread-safely."""
        with self._lock:
            counter[key_expr] += n

    def refuse(self, key_expr: str, kind: Refusal, detail: str | Callable[[], str]) -> None:
        """Count one refused message; log the first of each (key, kind) only (``detail`` may
        be a function, called then: formatting a validation error costs more than counting)."""
        with self._lock:
            self.refused.setdefault(key_expr, collections.Counter())[kind] += 1
            if kind == "invalid":
                self.invalid[key_expr] += 1
            elif kind == "overflow":
                self.dropped[key_expr] += 1
            first = (key_expr, kind) not in self._logged
            self._logged.add((key_expr, kind))
        if first:
            log.warning(
                "event=refused key=%s kind=%s detail=%r (further ones counted only)",
                key_expr,
                kind,
                detail() if callable(detail) else detail,
            )

    def record_invalid(self, key_expr: str, error: Exception) -> None:
        """Count a message that failed validation (the detail names pydantic's first error)."""
        self.refuse(
            key_expr, "invalid", lambda: f"{_error_kind(error)}: {str(error).splitlines()[:3]}"
        )

    def snapshot(self) -> dict[str, dict]:
        """Copies of every count, taken at one instant (for a heartbeat)."""
        with self._lock:
            return {
                "received": dict(self.received),
                "published": dict(self.published),
                "invalid": dict(self.invalid),
                "refused": {k: dict(v) for k, v in self.refused.items()},
            }


def _error_kind(error: Exception) -> str:
    if isinstance(error, ValidationError):
        first = error.errors()[0]
        loc = ".".join(str(p) for p in first.get("loc", ()))
        return f"{first.get('type', 'invalid')}@{loc}"
    return type(error).__name__


def source_of(sample: zenoh.Sample) -> str:
    """The publisher a sample says it comes from (zenoh's source info), else :data:`ANONYMOUS`."""
    info = sample.source_info
    return ANONYMOUS if info is None else str(info.source_id)


class Admission(Generic[M]):
    """What a sample of one key must pass before anything acts on it, in this order.

    1. size: at most the key's ``max_payload_bytes`` (checked on zenoh's thread, unparsed);
    2. validation: the schema, plausibility included (finite, in range, in the workspace);
    3. stamp: ``header.stamp_ns`` within [arrival - the key's ``max_age_s``,
       arrival + ``clock_skew_allowance_ms``]: a stamp in the future is refused, not fresh;
    4. publisher (keys with one producer, ``KeySpec.producers``): the message comes from the
       session the key is locked to (:class:`~tmsbot.services.publisher_lock.PublisherLock`:
       the first heard, while its liveliness token lives); another session's is refused,
       ``second_publisher``;
    5. order (streams): ``header.seq`` grows per publisher (zenoh source id; samples without
       one count as one :data:`ANONYMOUS` publisher); a replayed or reordered message is refused,
       and so is a copy: a message stamped as one another publisher sent within the key's max
       age (two publishers do not measure at the same nanosecond; a copier keeps the stamp).

    Every refusal is counted by key and kind in :class:`Counters`. With the bus setting
    ``replay`` (a process fed by ``tmsbot play``) the age bound, the publisher lock and the
    order check are off: recorded stamps are old and a recording holds several runs of a
    publisher. Messages whose :meth:`~tmsbot.schemas.base.Message.stamp_exempt` says so skip
    3 and 5 (an e-stop engage). Without ``sessions`` (no liveliness known) there is no lock.
    Thread-safe: unwoken subscriptions admit on zenoh's threads. The report replays a recording
    through this same class (``services/recorder/report.py``).
    """

    def __init__(
        self, key_expr: str, model: type[M], spec: KeySpec | None, settings: BusSettings,
        counters: Counters, sessions: LiveSessions | None = None,
    ) -> None:  # fmt: skip
        self.key_expr = key_expr
        self.model = model
        self.max_payload_bytes = spec.max_payload_bytes if spec else SMALL_PAYLOAD_BYTES
        max_age_s = spec.max_age_s if spec else None
        self.max_age_ns = None if max_age_s is None or settings.replay else int(max_age_s * 1e9)
        self.skew_ns = int(settings.clock_skew_allowance_ms * 1e6)
        self.sequenced = spec is not None and spec.kind != "command" and not settings.replay
        self._counters = counters
        locked = spec is not None and spec.producers == "one" and not settings.replay
        self.lock = (
            PublisherLock(key_expr, spec.producer, sessions)
            if locked and sessions is not None
            else None
        )
        self._last_seq: collections.OrderedDict[str, int] = collections.OrderedDict()
        #: stamp -> source of the messages taken within the max age (copy check), and the
        #: (arrival, stamp) order they expire in.
        self._stamps: dict[int, str] = {}
        self._expiry: collections.deque[tuple[int, int]] = collections.deque()
        self._lock = threading.Lock()

    def size_ok(self, n_bytes: int) -> bool:
        """False (counted ``oversized``) when a payload is larger than the key allows."""
        if n_bytes <= self.max_payload_bytes:
            return True
        self._counters.refuse(
            self.key_expr, "oversized", f"{n_bytes} bytes > {self.max_payload_bytes}"
        )
        return False

    def admit(self, payload: bytes | Message, source: str, recv_ns: int) -> M | None:
        """The validated message, or None (counted by the kind of refusal).

        ``payload`` is the sample's bytes, or, from a publisher in this process
        (:class:`~tmsbot.services.bus_exchange.LocalExchange`), the message object itself:
        built through its model, so validated already; the stamp and order checks (3, 4) still
        apply.
        """
        if isinstance(payload, Message):
            message = payload
        else:
            try:
                message = self.model.from_json(payload)
            except (ValidationError, ValueError) as error:
                self._counters.record_invalid(self.key_expr, error)
                return None
        header = getattr(message, "header", None)
        if not isinstance(header, Header) or message.stamp_exempt():
            return message if self._publisher_ok(source, recv_ns) else None
        ahead_ns = header.stamp_ns - recv_ns
        if ahead_ns > self.skew_ns:
            self._counters.refuse(
                self.key_expr, "future", f"stamp {ahead_ns / 1e6:.0f} ms ahead of arrival"
            )
            return None
        if self.max_age_ns is not None and -ahead_ns > self.max_age_ns:
            self._counters.refuse(
                self.key_expr, "stale", f"stamp {-ahead_ns / 1e6:.0f} ms old on arrival"
            )
            return None
        if not self._publisher_ok(source, recv_ns):
            return None
        if self.sequenced and not self._in_order(source, header.seq, header.stamp_ns, recv_ns):
            return None
        return message

    def _publisher_ok(self, source: str, recv_ns: int) -> bool:
        """The publisher check (4): counted ``second_publisher`` when refused."""
        if self.lock is None:
            return True
        verdict = self.lock.check(session_of(source), recv_ns)
        if verdict.admitted:
            if verdict.changed:
                (log.warning if verdict.contested else log.info)(
                    "event=publisher detail=%r", verdict.detail
                )
            return True
        if verdict.contested:
            log.warning("event=contested detail=%r", verdict.detail)
        self._counters.refuse(self.key_expr, "second_publisher", verdict.detail)
        return False

    def _in_order(self, source: str, seq: int, stamp_ns: int, recv_ns: int) -> bool:
        with self._lock:
            last = self._last_seq.get(source)
            first = self._stamps.get(stamp_ns, source) if self.max_age_ns is not None else source
            if last is not None and seq <= last:
                why = f"seq {seq} after {last} from {source}"
            elif first != source:
                why = f"stamp {stamp_ns} already sent by {first}: a copy from {source}"
            else:
                why = None
                self._last_seq[source] = seq
                self._last_seq.move_to_end(source)
                if len(self._last_seq) > MAX_SOURCES:
                    self._last_seq.popitem(last=False)
                if self.max_age_ns is not None:
                    self._remember(stamp_ns, source, recv_ns)
        if why is not None:
            self._counters.refuse(self.key_expr, "replayed", why)
        return why is None

    def _remember(self, stamp_ns: int, source: str, recv_ns: int) -> None:
        """Keep the stamp of a message taken, for the max age (held: the lock)."""
        self._stamps.setdefault(stamp_ns, source)
        self._expiry.append((recv_ns, stamp_ns))
        while self._expiry and recv_ns - self._expiry[0][0] > self.max_age_ns:
            _, old = self._expiry.popleft()
            self._stamps.pop(old, None)
