"""calibrator wiring: serve the current calibration, run the procedure when the operator asks.

At start the calibration file (``calibration_file``) is loaded if it exists and published on
``calibrator/result``, then re-published every ``publish_period_s``; a zenoh queryable on the
same key answers ``session.get(key)`` with the newest result, so a service that starts late
gets it at once. ``operator/request`` action "calibrate" (detail "handeye" or
"intrinsics+handeye") runs :func:`procedure.collect_and_calibrate` through :class:`BusRig`,
saves the file (result + pose pairs) and publishes the new result. A failed run leaves the
current calibration in place and says why in the log and the heartbeat's ``last_error``.
"""

from __future__ import annotations

import asyncio
import datetime
import logging

import numpy as np

from tmsbot.schemas import CalibrationResult, OperatorRequest, now_ns
from tmsbot.services.calibrator import procedure, result_file
from tmsbot.services.calibrator.config import CalibratorSettings
from tmsbot.services.service import Service

log = logging.getLogger("tmsbot.calibrator")

DETAILS = {"handeye": False, "intrinsics+handeye": True, "": False}


async def run_and_save(
    rig, settings: CalibratorSettings, seed: int, *, intrinsics: bool, version: int, seq: int = 0
) -> tuple[procedure.CalibrationOutcome, CalibrationResult]:
    """Run the procedure on ``rig``, save the calibration file, return (outcome, result).

    With ``settings.return_to_start`` the arm goes back to where it was before, whether the
    procedure succeeded or not: the calibration poses hold the board between camera and head.
    """
    T_before = None
    if settings.return_to_start:
        try:
            T_before = await rig.current_flange()
        except TimeoutError:  # no arm state: the procedure will say why it cannot start
            T_before = None
    try:
        outcome = await procedure.collect_and_calibrate(
            rig, settings, np.random.default_rng(seed), intrinsics=intrinsics
        )
    finally:
        if T_before is not None and not await rig.move_flange(T_before):
            log.warning("event=return_failed detail='could not go back to the pose before'")
    camera = rig.camera_intrinsics() if hasattr(rig, "camera_intrinsics") else None
    camera_id = settings.camera_id or (camera.camera_id if camera is not None else "unknown")
    stamp = now_ns()
    path = settings.calibration_path()
    result = result_file.calibration_result(
        outcome.result,
        stamp_ns=stamp,
        created_iso=datetime.datetime.fromtimestamp(stamp / 1e9, datetime.UTC).isoformat(),
        robot_id=settings.robot_id,
        camera_id=camera_id,
        seq=seq,
        version=version,
        intrinsics=outcome.camera_intrinsics(camera_id) or camera,
        data_file=str(path),
    )
    result_file.save(path, result, outcome.pairs(settings))
    return outcome, result


class CalibratorService(Service):
    name = "calibrator"
    Settings = CalibratorSettings

    def __init__(self, settings: CalibratorSettings, bus) -> None:
        super().__init__(settings, bus)
        self.current: CalibrationResult | None = None
        self._payload: bytes | None = None  # newest result, ready for the queryable
        self.state = "idle"
        self.runs = {"ok": 0, "failed": 0, "refused": 0}
        self._rig = None
        self._task: asyncio.Task | None = None

    # ----- serving ---------------------------------------------------------------------------
    def _on_query(self, query) -> None:
        # zenoh thread: answer from the bytes kept ready, never block
        payload = self._payload
        if payload is None:
            query.reply_err(b"no calibration yet")
        else:
            query.reply(self._key, payload)

    def _publish(self) -> None:
        if self.current is None:
            return
        message = self.current.model_copy(
            update={
                "header": self.pub.header(
                    stamp_ns=self.current.header.stamp_ns, frame_id=self.current.header.frame_id
                )
            }
        )
        self.pub.put(message)
        self._payload = message.to_json()

    def _set_current(self, result: CalibrationResult) -> None:
        self.current = result
        self._payload = result.to_json()
        self._publish()

    def _load(self) -> None:
        path = self.settings.calibration_path()
        if not path.exists():
            log.info("event=no_calibration_file path=%s", path)
            return
        try:
            result, pairs = result_file.load(path)
        except (ValueError, OSError) as error:
            self.last_error = f"cannot load {path}: {error}"
            self.degraded = True
            log.error("event=calibration_load_failed path=%s error=%r", path, str(error))
            return
        log.info(
            "event=calibration_loaded path=%s version=%d poses=%d created=%s",
            path,
            result.version,
            len(pairs.M),
            result.created_iso,
        )
        self._set_current(result)

    async def _republish(self) -> None:
        while True:
            await asyncio.sleep(self.settings.publish_period_s)
            self._publish()

    # ----- calibrating -----------------------------------------------------------------------
    async def _calibrate(self, request: OperatorRequest) -> None:
        from tmsbot.services.calibrator.rig_bus import BusRig

        if self._rig is None:
            self._rig = BusRig(self.bus, self.settings)
        self.state = "running"
        seed = request.header.stamp_ns % (2**32)
        version = (self.current.version + 1) if self.current is not None else 1
        log.info("event=calibrate_start detail=%r seed=%d", request.detail, seed)
        try:
            outcome, result = await run_and_save(
                self._rig,
                self.settings,
                seed,
                intrinsics=DETAILS[request.detail],
                version=version,
                seq=0,
            )
        except (procedure.CalibrationError, ValueError, RuntimeError, TimeoutError) as error:
            self.runs["failed"] += 1
            self.last_error = f"calibration failed: {error}"
            log.error("event=calibrate_failed error=%r", str(error))
            return
        finally:
            self.state = "idle"
        self.runs["ok"] += 1
        if outcome.warning:
            log.warning("event=calibration_warning detail=%r", outcome.warning)
        log.info(
            "event=calibrate_done version=%d poses=%d test_rms_mm=%.3f sigma_T_base_cam=%s file=%s",
            result.version,
            result.n_poses,
            result.test.rms_mm,
            [round(x, 4) for x in result.sigma_T_base_cam],
            result.data_file,
        )
        self._set_current(result)

    async def run(self) -> None:
        self.pub = self.bus.publisher("calibrator/result", CalibrationResult)
        self._key = self.bus.key("calibrator/result")
        queryable = self.bus.session.declare_queryable(self._key, self._on_query)
        requests = self.bus.subscribe("operator/request", OperatorRequest)
        try:
            self._load()
            republish = asyncio.create_task(self._republish())
            try:
                async for request in requests:
                    if request.action != "calibrate":
                        continue
                    if request.detail not in DETAILS:
                        self.runs["refused"] += 1
                        log.warning("event=calibrate_refused detail=%r", request.detail)
                        continue
                    if self._task is not None and not self._task.done():
                        self.runs["refused"] += 1
                        log.warning("event=calibrate_refused reason=already_running")
                        continue
                    self._task = asyncio.create_task(self._calibrate(request))
            finally:
                republish.cancel()
                if self._task is not None:
                    self._task.cancel()
        finally:
            queryable.undeclare()

    def detail(self) -> dict[str, str]:
        d = {"state": self.state, **{f"runs_{k}": str(v) for k, v in self.runs.items()}}
        if self.current is not None:
            d["version"] = str(self.current.version)
            d["created"] = self.current.created_iso
        else:
            d["version"] = "none"
        return d
