"""The view's admission: a sample is shown only if a consumer of its key would have taken it.

``tmsbot view`` subscribes to every key of the rig as raw samples. Without this, a second
session publishing on a producer's key (a forger, a stray test) was drawn live in Foxglove
while every service refused it. :class:`LiveAdmission` runs each registered key's samples
through the bus's own :class:`~tmsbot.services.bus_admission.Admission` (validation, stamp, the
publisher lock over the bus's live liveliness tokens, order), as the bus's typed
subscriptions do, and counts every refusal by key and kind in the bus's counters.
"""

from __future__ import annotations

import collections

from tmsbot.schemas.keys import spec_for_key
from tmsbot.services.bus import Bus
from tmsbot.services.bus_admission import Admission


class LiveAdmission:
    """``admit(key_expr, payload, source, recv_ns) -> bool`` for the samples of ``bus``.

    Unregistered keys pass (nothing to check them against). Call on one thread (the view
    calls it in the event loop).
    """

    def __init__(self, bus: Bus) -> None:
        self._bus = bus
        self._admissions: dict[str, Admission | None] = {}

    def __call__(self, key_expr: str, payload: bytes, source: str, recv_ns: int) -> bool:
        admission = self._admissions.get(key_expr, False)
        if admission is False:
            spec = spec_for_key(key_expr)
            bus = self._bus
            admission = self._admissions[key_expr] = (
                None
                if spec is None
                else Admission(key_expr, spec.model, spec, bus.settings, bus.counters, bus.sessions)
            )
        if admission is None:
            return True
        if not admission.size_ok(len(payload)):
            return False
        return admission.admit(payload, source, recv_ns) is not None

    def refused(self) -> dict[str, int]:
        """Refusals so far by kind (``second_publisher``, ``invalid``, ``stale`` ...)."""
        by_kind: collections.Counter[str] = collections.Counter()
        for kinds in self._bus.counters.snapshot()["refused"].values():
            by_kind.update(kinds)
        return dict(sorted(by_kind.items()))
