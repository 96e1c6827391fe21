"""Several services in one process: one zenoh session, and messages handed over as objects."""

from __future__ import annotations

import collections
import contextlib
import time

import zenoh

from tmsbot.schemas.base import Message
from tmsbot.services.bus_config import BusSettings, zenoh_config
from tmsbot.services.bus_subscriptions import Subscription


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
