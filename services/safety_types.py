"""Safety types every service that gates motion shares: a refusal and a once-per-transition latch.

The motion-compensator and the robot-driver both turn per-message refusals (:class:`Verdict`)
into one ``SafetyEvent`` per change of state (:class:`SafetyLatch`); neither owns these types.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

__all__ = ["SafetyLatch", "Transition", "Verdict"]


@dataclass(frozen=True)
class Verdict:
    """Why an input was refused: ``kind`` is a ``SafetyEvent`` kind, ``detail`` says by how much."""

    kind: str
    detail: str


@dataclass(frozen=True)
class Transition:
    """A change of safety state to announce once: ``kind`` (or ``"resume"``), ``action``, detail."""

    kind: str
    action: str
    detail: str


class SafetyLatch:
    """Turns a per-message verdict stream into one event per transition, and counts them.

    ``update(verdict)`` returns a :class:`Transition` when the state changes (ok -> refused,
    one reason or action -> another, refused -> ok: ``resume``), else None. ``counts`` holds
    how many messages each kind refused; ``events`` how many transitions were announced.
    """

    def __init__(self, action: str = "hold") -> None:
        self.action = action
        self.active: str | None = None
        self.active_action: str | None = None
        self.counts: collections.Counter[str] = collections.Counter()
        self.events = 0

    def update(self, verdict: Verdict | None, action: str | None = None) -> Transition | None:
        if verdict is None:
            if self.active is None:
                return None
            cleared, self.active = self.active, None
            self.events += 1
            return Transition("resume", "resume", f"{cleared} cleared")
        self.counts[verdict.kind] += 1
        action = action or self.action
        if (verdict.kind, action) == (self.active, self.active_action):
            return None
        self.active, self.active_action = verdict.kind, action
        self.events += 1
        return Transition(verdict.kind, action, verdict.detail)
