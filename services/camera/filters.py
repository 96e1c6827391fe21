"""Optional depth clean-up before publication: a temporal median and a depth-edge filter.

Pure: uint16 millimetre images in, uint16 millimetre images out (0 = no measurement); no bus,
no clock. Both are off by default in the camera service.
"""

from __future__ import annotations

import numpy as np


def check_depth_mm(depth_mm: np.ndarray) -> np.ndarray:
    """Return ``depth_mm`` if it is a 2-D uint16 array, else raise ValueError."""
    if not isinstance(depth_mm, np.ndarray) or depth_mm.ndim != 2:
        raise ValueError(f"depth_mm must be (H, W), got {getattr(depth_mm, 'shape', None)}")
    if depth_mm.dtype != np.uint16:
        raise ValueError(f"depth_mm must be uint16 millimetres, got {depth_mm.dtype}")
    return depth_mm


def drop_depth_edges(depth_mm: np.ndarray, jump_mm: int) -> np.ndarray:
    """Zero the pixels on both sides of a depth discontinuity.

    A valid pixel whose valid 4-neighbour differs from it by more than ``jump_mm`` is set to 0;
    such pixels are mostly "flying pixels" that mix foreground and background.

    Parameters
    ----------
    depth_mm : (H, W) uint16
        Depth in millimetres, 0 = no measurement.
    jump_mm : int
        Largest depth step (mm) between neighbours that is kept; must be > 0.

    Returns
    -------
    (H, W) uint16
        A new image.
    """
    check_depth_mm(depth_mm)
    if jump_mm <= 0:
        raise ValueError(f"jump_mm must be > 0, got {jump_mm}")
    z = depth_mm.astype(np.int32)
    valid = z > 0
    edge = np.zeros(z.shape, dtype=bool)
    # Horizontal and vertical neighbour pairs; a pair counts only when both pixels are valid.
    for a, b, va, vb, ea, eb in (
        (z[:, 1:], z[:, :-1], valid[:, 1:], valid[:, :-1], edge[:, 1:], edge[:, :-1]),
        (z[1:, :], z[:-1, :], valid[1:, :], valid[:-1, :], edge[1:, :], edge[:-1, :]),
    ):
        jump = (np.abs(a - b) > jump_mm) & va & vb
        ea |= jump
        eb |= jump
    out = depth_mm.copy()
    out[edge] = 0
    return out


class TemporalMedian:
    """Per-pixel median over the last ``n_frames`` frames, over the frames valid there.

    A pixel invalid in the newest frame stays invalid (the filter never fills holes with
    older data); otherwise its value is the lower median of its non-zero values in the window.
    The window restarts when the image size changes or after :meth:`reset`.

    Parameters
    ----------
    n_frames : int
        Window length, >= 2.
    """

    def __init__(self, n_frames: int = 3) -> None:
        if n_frames < 2:
            raise ValueError(f"n_frames must be >= 2, got {n_frames}")
        self.n_frames = int(n_frames)
        self._window: np.ndarray | None = None  # (n, H, W) uint16 ring buffer
        self._count = 0
        self._next = 0

    def reset(self) -> None:
        """Forget the frames seen so far."""
        self._window = None
        self._count = self._next = 0

    def apply(self, depth_mm: np.ndarray) -> np.ndarray:
        """Add ``depth_mm`` (H, W) uint16 to the window; return the filtered (H, W) uint16 image."""
        check_depth_mm(depth_mm)
        if self._window is None or self._window.shape[1:] != depth_mm.shape:
            self._window = np.zeros((self.n_frames, *depth_mm.shape), dtype=np.uint16)
            self._count = self._next = 0
        self._window[self._next] = depth_mm
        self._next = (self._next + 1) % self.n_frames
        self._count = min(self._count + 1, self.n_frames)
        frames = self._window if self._count == self.n_frames else self._window[: self._count]
        median = _median3(frames) if frames.shape[0] == 3 else _median_sorted(frames)
        median[depth_mm == 0] = 0
        return median


def _median_sorted(frames: np.ndarray) -> np.ndarray:
    """Lower median of the non-zero values along axis 0 of (n, H, W) uint16 (0 if none)."""
    ordered = np.sort(frames, axis=0)  # zeros (invalid) first
    n = frames.shape[0]
    k = np.count_nonzero(frames, axis=0)
    index = np.clip(n - k + (k - 1) // 2, 0, n - 1)
    return np.take_along_axis(ordered, index[None], axis=0)[0]


def _median3(frames: np.ndarray) -> np.ndarray:
    """:func:`_median_sorted` for n = 3 by min/max, without a sort (~10x faster)."""
    a, b, c = frames
    # Zeros are the smallest values, so the plain median of 3 is already the lower median of
    # the valid values when 2 or 3 are valid; it is 0 only when at most one is, and that one is
    # then the maximum.
    med = np.maximum(np.minimum(a, b), np.minimum(np.maximum(a, b), c))
    return np.where(med > 0, med, np.maximum(np.maximum(a, b), c))


class DepthFilter:
    """The camera's filter chain: temporal median, then the edge filter (each optional).

    Parameters
    ----------
    temporal_median_frames : int
        Window of the temporal median; 0 or 1 = off.
    edge_jump_mm : int
        Threshold of :func:`drop_depth_edges`; 0 = off.
    """

    def __init__(self, temporal_median_frames: int = 0, edge_jump_mm: int = 0) -> None:
        if temporal_median_frames < 0 or edge_jump_mm < 0:
            raise ValueError("temporal_median_frames and edge_jump_mm must be >= 0")
        self.median = TemporalMedian(temporal_median_frames) if temporal_median_frames > 1 else None
        self.edge_jump_mm = int(edge_jump_mm)

    @property
    def active(self) -> bool:
        """True when at least one filter is on."""
        return self.median is not None or self.edge_jump_mm > 0

    def reset(self) -> None:
        if self.median is not None:
            self.median.reset()

    def apply(self, depth_mm: np.ndarray) -> np.ndarray:
        """Filtered copy of ``depth_mm`` (H, W) uint16 (the input itself when no filter is on)."""
        check_depth_mm(depth_mm)
        out = depth_mm
        if self.median is not None:
            out = self.median.apply(out)
        if self.edge_jump_mm > 0:
            out = drop_depth_edges(out, self.edge_jump_mm)
        return out
