"""A running protocol: which pulse is due when, and what happens to it (fired, held back,
skipped), through pause, resume and abort. Pure: times come in as arguments.

States: ``ready`` (not started), ``running``, ``paused`` (by the operator), ``done`` (every
pulse delivered or skipped), ``aborted`` (by the operator or a device error).

Hold-back: when a pulse falls due and the gate is closed, ``hold_policy="hold"`` keeps it
and the rest of the protocol waiting: once the gate opens, the pulse fires and every later
pulse moves by the time held, so bursts and trains keep their own timing.
``hold_policy="skip"`` drops the pulse (counted) and keeps the schedule's clock. A pause
moves the rest of the protocol by its length in the same way. Every pulse held back is
counted once, under the reason the gate gave when it fell due.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from tmsbot.services.stimulator.protocols import Protocol

State = Literal["ready", "running", "paused", "done", "aborted"]


@dataclass(frozen=True)
class Due:
    """A pulse to fire now: ``index`` in the protocol, ``due_ns`` when the (shifted) schedule
    wanted it, ``planned_ns`` the unshifted plan, ``held_ns`` how long it was held back."""

    index: int
    due_ns: int
    planned_ns: int
    held_ns: int
    hold_reason: str


@dataclass
class Schedule:
    protocol: Protocol
    hold_policy: Literal["hold", "skip"] = "hold"
    state: State = "ready"
    start_ns: int = 0
    #: Index of the next pulse to deliver.
    next_index: int = 0
    #: Total time the schedule has been moved by holds and pauses (ns).
    shift_ns: int = 0
    fired: int = 0
    held_back: collections.Counter[str] = field(default_factory=collections.Counter)
    skipped: collections.Counter[str] = field(default_factory=collections.Counter)
    detail: str = ""
    _offsets_ns: np.ndarray = field(init=False, repr=False)
    _paused_at_ns: int | None = field(default=None, repr=False)
    #: (when the gate held the next pulse, why) while it is held.
    _held: tuple[int, str] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._offsets_ns = self.protocol.planned_offsets_ns()

    @property
    def n_pulses(self) -> int:
        return int(self._offsets_ns.size)

    @property
    def holding(self) -> str | None:
        """Why the next pulse is held back now, or None."""
        return None if self._held is None else self._held[1]

    def start(self, t_ns: int) -> None:
        if self.state != "ready":
            raise ValueError(f"cannot start a schedule that is {self.state}")
        self.state, self.start_ns = "running", t_ns

    def pause(self, t_ns: int) -> None:
        if self.state == "running":
            self.state, self._paused_at_ns = "paused", t_ns

    def resume(self, t_ns: int) -> None:
        if self.state == "paused":
            self.shift_ns += max(0, t_ns - self._paused_at_ns)
            if self._held is not None:  # a hold that straddles the pause: restart its clock
                self._held = (t_ns, self._held[1])
            self.state, self._paused_at_ns = "running", None

    def abort(self, t_ns: int, reason: str = "operator") -> None:
        del t_ns
        if self.state in ("ready", "running", "paused"):
            self.state, self.detail = "aborted", reason

    def planned_ns(self, index: int) -> int:
        return self.start_ns + int(self._offsets_ns[index])

    def next_due_ns(self) -> int | None:
        """When the next pulse is due (shifted by holds and pauses), or None if none is."""
        if self.state != "running" or self.next_index >= self.n_pulses:
            return None
        return self.planned_ns(self.next_index) + self.shift_ns

    def step(self, t_ns: int, gate_open: bool, reason: str = "") -> Due | None:
        """Decide the next pulse at ``t_ns`` given the gate (``reason``: why it is closed).

        Returns the pulse to fire now, or None (nothing due yet, held back, or skipped).
        The caller fires it and calls :meth:`fired_one` (or :meth:`abort`).
        """
        due = self.next_due_ns()
        if due is None or t_ns < due:
            return None
        i = self.next_index
        if not gate_open:
            if self.hold_policy == "skip":
                self.skipped[reason] += 1
                self._advance()
                return None
            if self._held is None:
                self._held = (t_ns, reason)
                self.held_back[reason] += 1
            return None
        held_ns, hold_reason = 0, ""
        if self._held is not None:
            # The rest of the schedule moves by the time this pulse waited past its due time.
            held_ns, hold_reason = max(0, t_ns - due), self._held[1]
            self.shift_ns += held_ns
            self._held = None
        return Due(i, due + held_ns, self.planned_ns(i), held_ns, hold_reason)

    def fired_one(self) -> None:
        """The pulse :meth:`step` returned was delivered."""
        self.fired += 1
        self._advance()

    def _advance(self) -> None:
        self.next_index += 1
        if self.next_index >= self.n_pulses:
            self.state = "done"
