"""Slip of the head reference: re-fits of the registration on fresh head clouds, compared at the
cortical targets with the registration in use, raise an event when they drift apart by more
than both fits' uncertainty explains (the patient pushed the headrest, the tracker was
re-initialised off, the face changed).

Pure: ``SlipMonitor.update(T_frame_mri_refit, predicted_tre_mm, stamp_ns)`` with no clock and
no bus inside; the caller re-fits (``registration.register_face(..., T_init=in_use)``, ~0.1 s
of ICP on a 10-frame cloud) as often as it can.

Rule: the displacement of each target between the re-fit and the registration in use is
averaged over the last ``window`` re-fits; the mean's uncertainty is
``sqrt(tre_in_use^2 + mean(tre_refit^2) / n)`` (the in-use error is common to every re-fit, the
re-fits' own errors average); a slip is a mean displacement over ``max(min_slip_mm,
k_sigma x that)``. The event latches until ``accept`` takes a new registration.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SlipEvent:
    """A detected slip.

    Attributes
    ----------
    stamp_ns : int
        Stamp of the re-fit that confirmed it.
    drift_mm : float
        Mean displacement at the worst target over the window (mm).
    limit_mm : float
        The limit it exceeded (mm).
    first_stamp_ns : int
        Stamp of the oldest re-fit in the window (the slip happened at or before it).
    reason : str
        One line for the log and the safety event.
    """

    stamp_ns: int
    drift_mm: float
    limit_mm: float
    first_stamp_ns: int
    reason: str


class SlipMonitor:
    """Watches re-fits of the registration against the one in use (module docstring).

    Parameters
    ----------
    T_frame_mri : (4, 4)
        The registration in use (MRI metres into the frame the re-fits are made in).
    tre_in_use_mm : float
        Its predicted TRE at the targets (mm).
    targets_mri_mm : (k, 3)
        Where drift matters (the cortical targets), MRI RAS mm.
    window : int
        Re-fits averaged.
    min_slip_mm : float
        Smallest drift ever called a slip (mm).
    k_sigma : float
        Drift limit in units of the mean's uncertainty.
    """

    def __init__(
        self,
        T_frame_mri: np.ndarray,
        tre_in_use_mm: float,
        targets_mri_mm: np.ndarray,
        window: int = 4,
        min_slip_mm: float = 1.5,
        k_sigma: float = 3.0,
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if not np.isfinite(tre_in_use_mm) or tre_in_use_mm < 0.0:
            raise ValueError(f"tre_in_use_mm must be finite and >= 0, got {tre_in_use_mm}")
        q = np.atleast_2d(np.asarray(targets_mri_mm, dtype=np.float64))
        if q.ndim != 2 or q.shape[1] != 3:
            raise ValueError(f"targets_mri_mm must be (k, 3), got {q.shape}")
        self._q = np.hstack([q * 1e-3, np.ones((len(q), 1))])
        self.window = int(window)
        self.min_slip_mm = float(min_slip_mm)
        self.k_sigma = float(k_sigma)
        self._recent: deque[tuple[int, np.ndarray, float]] = deque(maxlen=self.window)
        self.event: SlipEvent | None = None
        self.accept(T_frame_mri, tre_in_use_mm)

    def accept(self, T_frame_mri: np.ndarray, tre_in_use_mm: float) -> None:
        """Take a (new) registration into use: the window and any latched event are cleared."""
        T = np.asarray(T_frame_mri, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"T_frame_mri must be a finite (4, 4), got {T.shape}")
        self._targets_in_use_mm = 1e3 * (self._q @ T.T)[:, :3]
        self.tre_in_use_mm = float(tre_in_use_mm)
        self._recent.clear()
        self.event = None

    def limit_mm(self) -> float:
        """The drift limit for the re-fits now in the window (mm)."""
        if not self._recent:
            return np.inf
        refit_var = float(np.mean([t * t for _, _, t in self._recent]))
        sigma = np.sqrt(self.tre_in_use_mm**2 + refit_var / len(self._recent))
        return max(self.min_slip_mm, self.k_sigma * sigma)

    def update(
        self, T_frame_mri_refit: np.ndarray, predicted_tre_mm: float, stamp_ns: int
    ) -> SlipEvent | None:
        """Add a re-fit; the event when this one confirms a slip, else None (also while one
        is latched: ``event`` holds it)."""
        T = np.asarray(T_frame_mri_refit, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.isfinite(predicted_tre_mm):
            return None  # a failed re-fit says nothing about slip
        moved = 1e3 * (self._q @ T.T)[:, :3] - self._targets_in_use_mm
        self._recent.append((int(stamp_ns), moved, float(predicted_tre_mm)))
        if self.event is not None or len(self._recent) < self.window:
            return None
        mean = np.mean([m for _, m, _ in self._recent], axis=0)  # (k, 3)
        drift = float(np.linalg.norm(mean, axis=1).max())
        limit = self.limit_mm()
        if drift <= limit:
            return None
        first = self._recent[0][0]
        self.event = SlipEvent(
            int(stamp_ns),
            drift,
            limit,
            first,
            f"head reference slipped: re-fits on fresh frames sit {drift:.1f} mm from the "
            f"registration in use at the target (limit {limit:.1f} mm over {self.window} "
            "re-fits): re-register before stimulating",
        )
        return self.event
