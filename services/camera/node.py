"""camera wiring: a frame source in; ``camera/depth``, ``camera/ir``, ``camera/intrinsics`` out.

Each frame is re-headed (this publisher's seq, ``frame_id``, the stamp the source chose and the
source stamp) and given intrinsics (its own, else the settings'), depth-corrected when a
correction file is configured (``depth_correction_file``: one table lookup per measured
pixel, on the frame's ``roi`` only), filtered when a filter is on, then published; nothing is
queued. Gaps in the source's own ``header.seq`` are counted per stream.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import threading

import numpy as np

from tmsbot.schemas import CameraIntrinsics, DepthFrame, InfraredFrame
from tmsbot.services.camera.config import CameraSettings
from tmsbot.services.camera.filters import DepthFilter
from tmsbot.services.camera.sources.device import DeviceSource
from tmsbot.services.camera.sources.replay import ReplaySource
from tmsbot.services.camera.sources.rosbag import RosbagSource
from tmsbot.services.camera.sources.sim import SimSource
from tmsbot.services.common.depth_correction import DepthCorrection
from tmsbot.services.common.depth_correction import load as load_depth_correction
from tmsbot.services.service import Service

log = logging.getLogger("tmsbot.camera")

#: Depth frames the heartbeat's relay figures are taken over (10 s at 30 Hz).
RELAY_WINDOW = 300


class SeqGaps:
    """Counts frames missing from a source's sequence numbers (a restart is not a gap)."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.missing = 0
        self.restarts = 0

    def see(self, seq: int) -> int:
        """Record ``seq``; return how many frames were missed just before it."""
        gap = 0
        if self.last is not None:
            if seq > self.last + 1:
                gap = seq - self.last - 1
            elif seq <= self.last:
                self.restarts += 1
        self.last = seq
        self.missing += gap
        return gap


def load_correction(path) -> DepthCorrection | None:
    """The depth correction of ``path`` (a ``tmsbot-depth-correction`` file), None for None.

    Raises
    ------
    ValueError
        When the file is not a readable depth-correction file (the service does not start
        on a correction it was told to use and cannot).
    """
    if path is None:
        return None
    try:
        corr = load_depth_correction(path)
    except OSError as error:
        raise ValueError(f"depth_correction_file {path}: {error}") from error
    corr.lut_mm()  # build the table now, not on the first frame
    log.info(
        "event=depth_correction file=%s camera_id=%s range_m=%.3f-%.3f outside=%s",
        path, corr.camera_id, corr.z_min_m, corr.z_max_m, corr.outside,
    )  # fmt: skip
    return corr


def correct_frame(frame: DepthFrame, correction: DepthCorrection) -> DepthFrame:
    """``frame`` with its depth corrected in place (data replaced; header, roi kept).

    ``16UC1``: the correction's lookup table on the ``roi`` rectangle only (dither fixed in
    the image); ``32FC1``: :meth:`DepthCorrection.apply_m`. Other encodings are returned as
    they are.
    """
    x, y, w, h = frame.roi or (0, 0, frame.width, frame.height)
    if frame.encoding == "16UC1":
        data = np.frombuffer(frame.data, dtype="<u2").reshape(h, w)
        frame.data = correction.apply_mm(data, x, y).astype("<u2").tobytes()
    elif frame.encoding == "32FC1":
        data = np.frombuffer(frame.data, dtype="<f4").reshape(h, w)
        frame.data = correction.apply_m(data).astype("<f4").tobytes()
    return frame


class CameraService(Service):
    name = "camera"
    Settings = CameraSettings

    def __init__(self, settings: CameraSettings, bus) -> None:
        super().__init__(settings, bus)
        s = settings
        self.default_intrinsics = CameraIntrinsics(
            width=s.width, height=s.height, fx=s.fx, fy=s.fy, cx=s.cx, cy=s.cy,
            camera_id=s.camera_id,
        )  # fmt: skip
        self.intrinsics: CameraIntrinsics | None = None
        self.filter = DepthFilter(s.temporal_median_frames, s.edge_jump_mm)
        #: The per-device depth correction, or None (frames unchanged).
        self.correction = load_correction(s.depth_correction_file)
        self._correction_checked: str | None = None
        self.gaps = {"depth": SeqGaps(), "ir": SeqGaps()}
        self.counts = {
            "depth": 0, "ir": 0, "size_mismatch": 0, "unsupported": 0, "depth_corrected": 0
        }  # fmt: skip
        #: Receive -> publish of the last depth frames (ms), received sources only.
        self.relay_ms: collections.deque[float] = collections.deque(maxlen=RELAY_WINDOW)
        #: Held by :meth:`on_frame` and the intrinsics beat: the simulator's depth frames are
        #: relayed on the bus's receiving thread (``relay_on_arrival``), beside the loop.
        self._lock = threading.Lock()
        self.source = self._make_source()
        self.depth_pub = bus.publisher("camera/depth", DepthFrame)
        self.ir_pub = bus.publisher("camera/ir", InfraredFrame)
        self.intrinsics_pub = bus.publisher("camera/intrinsics", CameraIntrinsics)

    def _make_source(self):
        s = self.settings
        if s.source == "sim":
            return SimSource(self.bus, on_arrival=s.relay_on_arrival)
        if s.source == "replay":
            return ReplaySource(
                s.replay_file, s.replay_loop, s.replay_rate, s.replay_depth_keys, s.replay_ir_keys
            )
        if s.source == "rosbag":
            return RosbagSource(s.rosbag_file, s.rosbag_depth_topic, s.replay_loop, s.replay_rate)
        return DeviceSource(s.device_api, s.device_index, self.default_intrinsics)

    async def run(self) -> None:
        log.info("event=camera_start source=%s filter=%s", self.settings.source, self.filter.active)
        beat = asyncio.create_task(self._intrinsics_beat())
        try:
            await self.source.run(self.on_frame)
        finally:
            beat.cancel()

    async def _intrinsics_beat(self) -> None:
        while True:
            await asyncio.sleep(self.settings.intrinsics_period_s)
            with self._lock:
                if self.intrinsics is not None:
                    self.intrinsics_pub.put(self.intrinsics)

    def on_frame(
        self,
        frame: DepthFrame | InfraredFrame,
        stamp_ns: int,
        source_stamp_ns: int,
        recv_ns: int = 0,
    ) -> None:
        """Re-head one source frame and publish it (the frame object is reused, not copied).

        ``recv_ns`` (wall clock, ns): when the frame's bytes reached this process, for a source
        that receives them (the simulator's keys); the relay's own time, receive to publish
        (decode, wake-up, re-head), is kept for the heartbeat (``relay_p50_ms``). Called from
        the loop or the bus's receiving thread (one at a time, under the service's lock).
        """
        with self._lock:
            self._on_frame(frame, stamp_ns, source_stamp_ns, recv_ns)

    def _on_frame(self, frame, stamp_ns: int, source_stamp_ns: int, recv_ns: int) -> None:
        kind = "depth" if isinstance(frame, DepthFrame) else "ir"
        self.gaps[kind].see(frame.header.seq)
        if kind == "ir":
            frame.header = self.ir_pub.header(stamp_ns, self.settings.frame_id, source_stamp_ns)
            self.ir_pub.put(frame)
            self.counts["ir"] += 1
            return
        if frame.encoding == "8UC1":
            self._reject("unsupported", f"depth encoding {frame.encoding}")
            return
        intrinsics = frame.intrinsics or self.default_intrinsics
        if (intrinsics.width, intrinsics.height) != (frame.width, frame.height):
            self._reject(
                "size_mismatch",
                f"intrinsics {intrinsics.width}x{intrinsics.height} for a "
                f"{frame.width}x{frame.height} frame",
            )
            return
        if intrinsics != self.intrinsics:
            self.intrinsics = intrinsics
            self.intrinsics_pub.put(intrinsics)
            log.info("event=intrinsics camera_id=%s %dx%d", intrinsics.camera_id,
                     intrinsics.width, intrinsics.height)  # fmt: skip
        header = self.depth_pub.header(stamp_ns, self.settings.frame_id, source_stamp_ns)
        if self.correction is not None:
            self._check_camera(intrinsics.camera_id)
            frame = correct_frame(frame, self.correction)
            self.counts["depth_corrected"] += 1
        if self.filter.active and frame.encoding == "16UC1":
            frame = DepthFrame.from_array(
                header, self.filter.apply(frame.to_array()), intrinsics=intrinsics
            )
        else:
            frame.header, frame.intrinsics = header, intrinsics
        self.depth_pub.put(frame)
        self.counts["depth"] += 1
        if recv_ns > 0:
            self.relay_ms.append((frame.header.sent_ns - recv_ns) / 1e6)

    def _check_camera(self, camera_id: str) -> None:
        if camera_id != self._correction_checked:
            self._correction_checked = camera_id
            if camera_id != self.correction.camera_id:
                log.warning(
                    "event=depth_correction_camera_mismatch file_camera=%s frame_camera=%s "
                    "(applied anyway)", self.correction.camera_id, camera_id,
                )  # fmt: skip

    def _reject(self, kind: str, why: str) -> None:
        self.counts[kind] += 1
        if self.counts[kind] == 1:
            log.warning("event=frame_rejected kind=%s detail=%s (further ones counted only)",
                        kind, why)  # fmt: skip
        self.last_error = why

    def detail(self) -> dict[str, str]:
        with self._lock:  # a frame may be relayed on the bus's thread meanwhile
            return self._detail()

    def _detail(self) -> dict[str, str]:
        d = {k: str(v) for k, v in self.counts.items()}
        d |= {
            "source": self.settings.source,
            "depth_gaps": str(self.gaps["depth"].missing),
            "ir_gaps": str(self.gaps["ir"].missing),
            "source_restarts": str(self.gaps["depth"].restarts),
            "filter": "on" if self.filter.active else "off",
            "depth_correction": "off" if self.correction is None else self.correction.camera_id,
        }
        if self.relay_ms:
            p50, p99 = np.percentile(np.asarray(self.relay_ms), [50, 99])
            d |= {"relay_p50_ms": f"{p50:.3f}", "relay_p99_ms": f"{p99:.3f}"}
        return d | self.source.detail()
