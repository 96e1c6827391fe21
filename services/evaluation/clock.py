"""Controller time to host time: a UR controller stamps each state with its own clock
(RTDE ``timestamp``, seconds since it started); the host receives it a little later, never
earlier. The least ``receive - timestamp`` over a recent window is the two clocks' offset plus
the smallest delay, so ``timestamp + offset`` stamps each state with the host time it was
measured at, free of the jitter of the link and of the polling (pure: numbers in, numbers out).
"""

from __future__ import annotations

from collections import deque


class ControllerClock:
    """Maps controller timestamps (s) to host times (ns) by the least delay over a window.

    Parameters
    ----------
    window_s : float
        How far back (controller seconds) the least delay is taken.
    """

    def __init__(self, window_s: float = 5.0) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        self.window_s = float(window_s)
        # (controller s, receive - timestamp ns), increasing delays: a monotonic deque whose
        # first entry is the window's least delay.
        self._delays: deque[tuple[float, int]] = deque()
        self._last_s = 0.0

    def stamp_ns(self, timestamp_s: float, received_ns: int) -> int:
        """The host time (ns) of a state stamped ``timestamp_s`` by the controller and received
        at ``received_ns`` (host clock)."""
        if self._delays and timestamp_s < self._last_s:  # the controller restarted
            self._delays.clear()
        self._last_s = float(timestamp_s)
        delay = int(received_ns) - round(timestamp_s * 1e9)
        while self._delays and self._delays[-1][1] >= delay:
            self._delays.pop()
        self._delays.append((float(timestamp_s), delay))
        while self._delays[0][0] < timestamp_s - self.window_s:
            self._delays.popleft()
        return round(timestamp_s * 1e9) + self._delays[0][1]
