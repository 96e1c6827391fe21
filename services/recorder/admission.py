"""What a consumer would have taken from a recording: the bus's own admission, replayed.

The recorder writes every sample as it arrived (``log_time``: its receive time), on a channel
that names the publisher (zenoh's source id), and every liveliness token change on
:data:`LIVELINESS_TOPIC`. :class:`RecordAdmission` feeds them, in file order, through the same
:class:`~tmsbot.services.bus.Admission` a subscriber runs (validation, stamp, publisher lock,
order; imported, not copied), so the report and the simulator's truth in it use only what a
consumer would have admitted, and a forged message counts as refused, by kind. A key with one
producer whose record cannot be attributed to one session (the producer took it from a session
without its token, or two sessions that both hold the producer's token both published on it:
:class:`~tmsbot.services.publisher_lock.PublisherLock`) is *contested*.
"""

from __future__ import annotations

import collections
import json
import re

from tmsbot.schemas.base import Message
from tmsbot.schemas.keys import KeySpec
from tmsbot.services.bus_admission import ANONYMOUS, Admission, Counters
from tmsbot.services.bus_config import BusSettings
from tmsbot.services.publisher_lock import LiveSessions

#: The recording's topic of liveliness token changes (payload :func:`liveliness_payload`).
LIVELINESS_TOPIC = "/bus/liveliness"
#: ``header.sent_ns`` in the head of a payload (pydantic writes the header first).
_SENT = re.compile(rb'"header"\s*:\s*\{[^{}]*?"sent_ns"\s*:\s*(\d+)')
_HEAD_BYTES = 1024


def consumer_receive_ns(payload: bytes, log_ns: int) -> int:
    """When a consumer would have received a recorded sample: when it was sent
    (``header.sent_ns``), if that is before the recorder's own receive time ``log_ns``, else
    ``log_ns``. The recorder runs below the loop's priority and may take a sample hundreds of
    ms after the loop did (a demo's arm states 370-620 ms late at the recorder, judged by the
    arm keys' 250 ms bound): its receive time would make stale what no consumer found stale."""
    match = _SENT.search(payload[:_HEAD_BYTES])
    sent_ns = int(match.group(1)) if match else 0
    return sent_ns if 0 < sent_ns <= log_ns else log_ns


def liveliness_payload(token_key: str, alive: bool) -> bytes:
    """The JSON the recorder writes on :data:`LIVELINESS_TOPIC` for one token change."""
    return json.dumps({"token": token_key, "alive": alive}).encode()


class RecordAdmission:
    """One :class:`~tmsbot.services.bus.Admission` per recorded key, over one set of tokens.

    Call :meth:`token` for each :data:`LIVELINESS_TOPIC` message and :meth:`admit` for each
    sample, in file order.
    """

    def __init__(self) -> None:
        # The consumers' defaults, whatever this process's environment says (no replay).
        self.settings = BusSettings.model_construct(replay=False, clock_skew_allowance_ms=50.0)
        self.sessions = LiveSessions()
        self.counters = Counters()
        self._admissions: dict[str, Admission] = {}
        #: key -> publisher session -> messages admitted
        self.admitted: dict[str, collections.Counter[str]] = {}

    def token(self, payload: bytes) -> None:
        """A recorded liveliness change (ignored when unreadable)."""
        try:
            change = json.loads(payload)
            self.sessions.token(str(change["token"]), bool(change["alive"]))
        except (ValueError, KeyError, TypeError):
            return

    def admit(
        self, key_expr: str, spec: KeySpec, payload: bytes, publisher: str, log_ns: int
    ) -> Message | None:
        """The message if a consumer of ``key_expr`` would have taken it at ``log_ns`` from
        ``publisher`` (a recording without publishers: one anonymous one), else None (counted
        in :attr:`counters` by kind)."""
        admission = self._admissions.get(key_expr)
        if admission is None:
            admission = self._admissions[key_expr] = Admission(
                key_expr, spec.model, spec, self.settings, self.counters, self.sessions
            )
        if not admission.size_ok(len(payload)):
            return None
        recv_ns = consumer_receive_ns(payload, log_ns)
        message = admission.admit(payload, publisher or ANONYMOUS, recv_ns)
        if message is not None:
            owner = admission.lock.owner if admission.lock is not None else publisher
            self.admitted.setdefault(key_expr, collections.Counter())[owner or ANONYMOUS] += 1
        return message

    def contested(self) -> list[str]:
        """Keys whose record cannot be attributed to one producer session, sorted."""
        return sorted(
            key_expr
            for key_expr, admission in self._admissions.items()
            if admission.lock is not None and admission.lock.contested
        )

    def summary(self) -> dict:
        """The report's ``admission`` section: refusals by key and kind, the sessions each key
        was taken from, the contested keys."""
        refused = self.counters.snapshot()["refused"]
        by_kind: collections.Counter[str] = collections.Counter()
        for kinds in refused.values():
            by_kind.update(kinds)
        return {
            "what": "the recording replayed through the bus's admission "
            "(services/bus_admission.py): only what a consumer would have taken counts in the "
            "figures",
            "refused_total": int(sum(by_kind.values())),
            "refused_by_kind": dict(sorted(by_kind.items())),
            "refused": {k: dict(sorted(v.items())) for k, v in sorted(refused.items())},
            "sessions": {k: len(v) for k, v in sorted(self.admitted.items())},
            "contested": self.contested(),
        }
