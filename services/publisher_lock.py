"""One producer per key: which publisher session a consumer takes a key from (pure, no bus).

Every bus session declares a zenoh liveliness token ``tmsbot/<rig>/<chunk>/alive/<zid>``
(:func:`token_key`: the service's producer chunk and its zenoh session id) for as long as it
lives; zenoh withdraws it when the session closes, dies or loses its lease. :class:`LiveSessions`
keeps the tokens a process has heard of. A consumer keeps one :class:`PublisherLock` per key with
one producer (``KeySpec.producers == "one"``): the first publisher session it hears owns the key;
another session is refused (``second_publisher``) while the owner lives:

- an owner whose token was seen lives until the token is gone (a killed producer's successor
  is taken at its first message once zenoh has withdrawn the old token);
- an owner never seen with a token (a plain zenoh client, a tool, a sample without source
  info, which all count as one anonymous session) lives while it was heard within
  :data:`TOKENLESS_HOLD_NS`;
- a session holding the key's producer token (the chunk of the key's producer) takes the key
  from a live owner that does not hold it: the producer itself comes first. The messages the
  tokenless owner had sent cannot be told from forged ones: the key is marked *contested*, as
  it is when two sessions that both hold the producer's token both publish on it.

Times are the caller's (receive times, ns): the same code judges a live sample and a recorded
one (the report replays a recording through it, ``services/recorder/report.py``).
"""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass

#: The topic chunk of liveliness tokens: ``tmsbot/<rig>/<chunk>/alive/<zid>``.
ALIVE = "alive"
#: How long an owner without a token holds a key after its last message (ns).
TOKENLESS_HOLD_NS = 2_000_000_000
#: The session of a sample without zenoh source info (bus.ANONYMOUS says the same).
ANONYMOUS_SESSION = "anonymous"
_ZID = re.compile(r"zid: ([0-9a-f]+)")


def token_key(rig: str, chunk: str, zid: str) -> str:
    """The liveliness token of session ``zid`` of the service whose producer chunk is ``chunk``."""
    return f"tmsbot/{rig}/{chunk}/{ALIVE}/{zid}"


def token_expr(rig: str = "*") -> str:
    """Key expression of every session's token on ``rig`` (``*``: every rig)."""
    return f"tmsbot/{rig}/*/{ALIVE}/*"


def parse_token(key_expr: str) -> tuple[str, str] | None:
    """``(chunk, zid)`` of a token key, or None when ``key_expr`` is not one."""
    parts = key_expr.split("/")
    if len(parts) != 5 or parts[0] != "tmsbot" or parts[3] != ALIVE:
        return None
    return parts[2], parts[4]


def session_of(source: str) -> str:
    """The zenoh session id in a publisher's source string (``str(EntityGlobalId)``, also
    behind ``local:`` for a publisher of this process); the source itself when it names none
    (``anonymous``, a recording's ``other``)."""
    match = _ZID.search(source)
    return match.group(1) if match else source


class LiveSessions:
    """The liveliness tokens heard so far: which sessions live, and as which services.

    Thread-safe: zenoh's threads update it (:meth:`token`), admission reads it.
    """

    def __init__(self) -> None:
        self._chunks: dict[str, set[str]] = {}
        self._ever: set[str] = set()
        self._live: set[str] = set()
        self._lock = threading.Lock()

    def token(self, key_expr: str, alive: bool) -> tuple[str, str] | None:
        """A token appeared (``alive``) or was withdrawn; returns its ``(chunk, zid)``, None
        (ignored) for a key that is no token."""
        parsed = parse_token(key_expr)
        if parsed is None:
            return None
        chunk, zid = parsed
        with self._lock:
            chunks = self._chunks.setdefault(zid, set())
            if alive:
                chunks.add(chunk)
                self._ever.add(zid)
                self._live.add(key_expr)
            else:
                chunks.discard(chunk)
                self._live.discard(key_expr)
        return parsed

    def live_tokens(self) -> list[str]:
        """The token keys alive now, sorted."""
        with self._lock:
            return sorted(self._live)

    def has_token(self, zid: str) -> bool:
        """True while session ``zid`` holds any token."""
        with self._lock:
            return bool(self._chunks.get(zid))

    def ever_seen(self, zid: str) -> bool:
        """True when session ``zid`` was seen with a token at some time."""
        with self._lock:
            return zid in self._ever

    def holds(self, zid: str, chunk: str) -> bool:
        """True while session ``zid`` holds the token of producer ``chunk``."""
        with self._lock:
            return chunk in self._chunks.get(zid, ())


@dataclass(frozen=True)
class LockVerdict:
    """What :meth:`PublisherLock.check` decided about one message.

    ``admitted``: take it. ``changed``: the owner changed with it (``detail`` says from whom and
    why). ``contested``: from now on the key's record cannot be attributed to one producer.
    """

    admitted: bool
    changed: bool = False
    contested: bool = False
    detail: str = ""


_TAKEN = LockVerdict(True)


class PublisherLock:
    """The publisher session one consumer takes one key from (see the module's docstring).

    Parameters
    ----------
    key_expr
        The key, for the details.
    producer
        The producer chunk whose token gives a session precedence (``KeySpec.producer``).
    sessions
        The tokens heard by this process (or replayed from a recording).
    """

    def __init__(self, key_expr: str, producer: str, sessions: LiveSessions) -> None:
        self.key_expr = key_expr
        self.producer = producer
        self.sessions = sessions
        self.owner: str | None = None
        self._owner_heard_ns = 0
        #: Sessions whose messages were refused, and whether the record is contested.
        self.refused_sessions: set[str] = set()
        self.contested = False
        self._lock = threading.Lock()

    def _owner_alive(self, recv_ns: int) -> bool:
        owner = self.owner
        if self.sessions.has_token(owner):
            return True
        if self.sessions.ever_seen(owner):
            return False  # its token is gone: the session closed, died or lost its lease
        return recv_ns - self._owner_heard_ns <= TOKENLESS_HOLD_NS

    def check(self, zid: str, recv_ns: int) -> LockVerdict:
        """Whether a message from session ``zid``, received at ``recv_ns``, is taken."""
        with self._lock:
            if self.owner == zid:
                self._owner_heard_ns = recv_ns
                return _TAKEN
            if self.owner is None:
                self.owner, self._owner_heard_ns = zid, recv_ns
                return LockVerdict(True, changed=True, detail=f"{self.key_expr}: locked to {zid}")
            previous = self.owner
            claims = self.sessions.holds(zid, self.producer)
            if not self._owner_alive(recv_ns):
                why = "its token is gone" if self.sessions.ever_seen(previous) else "silent"
                detail = f"{self.key_expr}: {zid} takes over from {previous} ({why})"
                contested = False
            elif claims and not self.sessions.holds(previous, self.producer):
                detail = (
                    f"{self.key_expr}: {zid}, the {self.producer} session, takes over from "
                    f"{previous}, which holds no {self.producer} token: record contested"
                )
                contested = True
            else:
                self.refused_sessions.add(zid)
                if claims and not self.contested:
                    self.contested = True
                    return LockVerdict(
                        False,
                        contested=True,
                        detail=f"second publisher on {self.key_expr}: {zid} also holds the "
                        f"{self.producer} token (locked to {previous}): record contested",
                    )
                return LockVerdict(
                    False, detail=f"second publisher on {self.key_expr}: {zid} (locked to "
                    f"{previous})",
                )  # fmt: skip
            self.owner, self._owner_heard_ns = zid, recv_ns
            self.contested = self.contested or contested
            return LockVerdict(True, changed=True, contested=contested, detail=detail)
