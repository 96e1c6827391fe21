"""The motion compensator's logic: head poses, calibration, target and requests in; goals and
safety events out. No bus and no clock: every input carries its stamp and the time it is handled.

Modes (``Compensator.mode``):

- ``hold``: no goals. The start (unless ``initial_mode`` says otherwise), after an e-stop
  release, after a retract, after a path that ends in ``hold``.
- ``track``: one goal per head pose, ``T_base_coil = T_base_cam @ T_cam_head(ahead) @
  T_head_coil``, the head pose predicted ``downstream_delay_ms`` plus its own age ahead.
- ``approach`` / ``retreat``: goals at every tick along a head-relative path planned from the
  coil's pose (:mod:`approach`); the path's clock runs only while the gates pass. At its end
  ``approach`` hands over to ``after_approach``, ``retreat`` to ``hold``.
- re-approach (``resume=auto``, the default): after a pause (no goal for
  ``step_reference_max_age_ms``: a camera stall, a restarted tracker, a network hiccup) the
  head may be more than a step from the held coil. The step gate still refuses that jump, and
  instead of holding until an operator asks, the compensator plans a paced path from the held
  coil to the target (:func:`approach.plan_rejoin`: the straight chord when it keeps clear of
  the head, else the first approach's route) and follows it as an ``approach`` with every gate
  of one, then tracks again. Its start is a ``resume`` event that says why and how far.

- ``contact``: as ``track``, with the coil moved along its own axis by the force loop
  (:mod:`force`) so the scalp pushes back with ``contact_force_n``. Entered instead of
  ``track`` when ``target_mode`` is ``contact`` (after the approach, on a ``track`` request),
  once the F/T bias is zeroed on free-air readings. A force above ``force_limit_n`` backs the
  coil off along its axis and holds; a stale, frozen or jumping wrench stops the force loop
  and returns the coil to hover. Each is a ``force`` event. Once the cause is gone the session
  goes on by itself, announced as a ``force`` ``resume`` event: after a wrench fault the loop
  re-zeroes at hover on fresh free-air readings (none while the sensor repeats itself; a bias
  step is zeroed away) and touches again; after the force limit, ``force_reapproach_s`` later
  and with the coil off the scalp, an approach plans back to the target and contact follows.
  A pose gate's refusal in contact (the head lost, stale, too fast to follow) is no hold but
  a retract (held pressed, the head would press the coil), followed the same way.
  At most ``force_max_rearms`` such re-arms in ``force_rearm_window_s`` (a stale wrench, a
  link's fault, is not counted); past that the coil stays at hover (``track``) or held until
  the operator's next request.

Each mode is one entry of ``_POSE_MODES`` (driven by head poses) or ``_TICK_MODES`` (driven by
the clock ticks): another control mode is one more entry and one more handler. The class is
composed of three parts beside the inputs and the teach: the gates (:mod:`goal_gates`), the
contact session (:mod:`contact`) and the path modes (:mod:`path_following`); its inputs and
outputs are the values of :mod:`compensator_io`.

Every goal passes the gates of :mod:`safety`, in this order: inputs present (calibration,
target, a head pose), head reference unchanged since the teach, LOST, age (``max_pose_age_ms``),
speed, workspace, proximity, step; a passing goal is then limited to the coil speed limit. A
refused goal is not sent; the reason becomes a :class:`SafetyEvent` once per transition (the
:class:`SafetyLatch`). While tracking, a refusal of a kind in ``retract_on_kinds`` (or any, with
``retract_on_hold``), or a measured head coming closer to the held coil than the target allows,
sends one goal backed off along the coil axis and holds. The e-stop holds everything; its
release waits in ``hold`` for an operator request.
"""

from __future__ import annotations

import collections
import logging

import numpy as np

from tmsbot.schemas.geometry import check_transform, pose_from_vector
from tmsbot.services.motion_compensator import approach, goal, safety
from tmsbot.services.motion_compensator.compensator_io import (
    CoilPose,
    Event,
    Goal,
    HeadSample,
    Output,
)
from tmsbot.services.motion_compensator.config import MotionCompensatorSettings
from tmsbot.services.motion_compensator.contact import ContactSession
from tmsbot.services.motion_compensator.force import ForceLimits, ForceLoop
from tmsbot.services.motion_compensator.goal_gates import GoalGates
from tmsbot.services.motion_compensator.path_following import PathFollowing
from tmsbot.services.motion_compensator.predict import PoseHistory, fit_pose
from tmsbot.services.safety_types import SafetyLatch, Verdict

log = logging.getLogger("tmsbot.motion_compensator")


class Compensator(GoalGates, ContactSession, PathFollowing):
    """Coil goals from head poses, with the gates and modes described in the module docstring.

    Parameters
    ----------
    settings : MotionCompensatorSettings
    t_now_ns : int
        Construction time; the stamp of a target given in the settings.

    Every ``on_*`` method takes the handling time ``t_now_ns`` and the newest measured coil
    pose (``coil``, or None), and returns an :class:`Output`. ``on_*`` methods raise
    ValueError for an input that passed the schema but must not be acted on (a head pose in
    another frame); the caller announces it with :meth:`refuse`.
    """

    def __init__(self, settings: MotionCompensatorSettings, t_now_ns: int) -> None:
        s = self.settings = settings
        self.T_flange_coil = pose_from_vector(s.T_flange_coil, "T_flange_coil")
        self.T_head_coil: np.ndarray | None = (
            None
            if s.target_T_head_coil is None
            else pose_from_vector(s.target_T_head_coil, "target_T_head_coil")
        )
        self.target_stamp_ns = t_now_ns
        #: reference_stamp_ns of the head frame the target was taught in (None: not taught).
        self.target_reference_ns: int | None = None
        #: (reference_stamp_ns, clearance m) the held coil is judged against in a head frame
        #: other than the target's (:meth:`_closing_in`).
        self._closing_bar: tuple[int, float] | None = None
        self.T_base_cam: np.ndarray | None = None
        self.head = safety.HeadModel(np.array(s.head_semi_axes_m), np.array(s.head_centre_m))
        self.limits = approach.Limits.from_settings(s)
        self.lower = np.array(s.workspace_lower_m)
        self.upper = np.array(s.workspace_upper_m)
        self.history = PoseHistory(int(s.history_s * 1e9))
        self.mode: str = s.initial_mode
        if self.mode == "track" and s.target_mode == "contact":
            self.mode = "contact"
        self.estop = False
        self.latest: HeadSample | None = None
        self.speed_verdict: Verdict | None = None
        self.last_goal: tuple[int, np.ndarray] | None = None  # (handling time ns, T_base_coil)
        #: The force loop's axial offset when ``last_goal`` was set (m).
        self._goal_dz_m = 0.0
        self.path: approach.ApproachPath | None = None
        self.path_t_s = 0.0
        #: Why the current approach is a re-approach after a step hold (None: it is not one).
        self._rejoining: str | None = None
        #: Consecutive tracked head poses, each within the speed limit of and close in time to
        #: the one before (``plan_steady_poses``).
        self._steady = 0
        #: Age (ms) of the last goal when the step gate compared a goal with the held coil
        #: instead (a pause), for the latest step verdict; None: it compared with a goal.
        self._step_after_pause_ms: float | None = None
        self.latch = SafetyLatch()
        self.goals = 0
        self.force = ForceLoop(ForceLimits.from_settings(s), self.T_flange_coil)
        #: The force loop's own latch: its events are separate from the pose gates'.
        self.force_latch = SafetyLatch()
        self._over_limit = False
        #: Handling times of the automatic re-arms in the last ``force_rearm_window_s``.
        self._rearms: collections.deque[int] = collections.deque()
        #: Why the force loop is being re-armed (announced once it engages again), or None.
        self._rearming: str | None = None
        #: After a force-limit retract: when to approach the scalp again (ns), or None.
        self._reapproach_ns: int | None = None
        # Per-call state: the output being filled and the coil pose given with the input.
        self._out = Output()
        self._coil: CoilPose | None = None

    #: Modes that send a goal per head pose, and modes that send one per tick.
    _POSE_MODES = {"track": "_track", "contact": "_contact"}
    _TICK_MODES = {"approach": "_follow_path", "retreat": "_follow_path"}

    # ----------------------------------------------------------------- inputs
    def on_calibration(self, T_base_cam: np.ndarray, t_now_ns: int) -> Output:
        """A calibration ``T_base_cam`` (4, 4), m."""
        self._begin(None)
        self.T_base_cam = np.array(T_base_cam, dtype=np.float64)
        return self._end()

    def on_estop(self, engaged: bool, reason: str, t_now_ns: int) -> Output:
        """The operator's e-stop engaged or released."""
        self._begin(None)
        if engaged and not self.estop:
            self.estop, self.mode, self.path, self._rejoining = True, "hold", None, None
            self.force.release()
            self._rearming = self._reapproach_ns = None
            self._event("estop", "stop", reason or "operator e-stop", t_now_ns)
        elif not engaged and self.estop:
            self.estop = False
            self.latch.active = None
            self._event("resume", "resume", "e-stop released; holding until asked", t_now_ns)
        return self._end()

    def on_request(
        self,
        action: str,
        stamp_ns: int,
        t_now_ns: int,
        coil: CoilPose | None,
        T_base_coil: np.ndarray | None = None,
    ) -> Output:
        """An operator request (``teach_target``, ``hold``, ``track``, ``approach``, ``home``).

        ``stamp_ns`` is the request's stamp (a teach uses the head pose of that instant);
        ``T_base_coil`` (4, 4), optional, the coil pose to teach (else ``coil``'s).
        """
        self._begin(coil)
        if action in ("hold", "track", "approach", "home"):
            # The operator's word replaces an automatic re-approach (after a force-limit
            # retract, or a step hold after a pause).
            self._reapproach_ns = self._rejoining = None
        if action == "teach_target" and self.settings.target_source == "navigator":
            self._announce(
                Verdict("no_target", "teach refused: the target is the plan's"), t_now_ns
            )
        elif action == "teach_target":
            self._teach(stamp_ns, T_base_coil, t_now_ns)
        elif self.estop:
            self._announce(Verdict("estop", f"{action} refused"), t_now_ns)
        elif action == "hold":
            self.mode, self.path = "hold", None
        elif action == "track":
            self.mode, self.path = self._tracking_mode(), None
        elif action in ("approach", "home"):
            self.mode = "approach" if action == "approach" else "retreat"
            self.path = None  # planned on the next tick, from the current coil pose
        return self._end()

    def on_planned_target(
        self,
        T_head_coil: np.ndarray | None,
        reference_stamp_ns: int,
        stamp_ns: int,
        t_now_ns: int,
        reason: str = "",
    ) -> Output:
        """The navigator's target (``target_source`` navigator): ``T_head_coil`` (4, 4) m in the
        head frame of ``reference_stamp_ns`` (``T_head_mri @ T_mri_coil`` of an accepted
        registration), or None (refused, slipped, registering): no target, and a coil moving
        to or with it holds (``reason`` in the event). The approach then runs as for a taught
        target; a target deeper in the head model than ``max_target_depth_m`` is refused."""
        self._begin(None)
        T = None if T_head_coil is None else check_transform(T_head_coil, "T_head_coil")
        depth_m = 0.0 if T is None else -float(self.head.distance_m(T[None, :3, 3])[0])
        if T is not None and depth_m > self.settings.max_target_depth_m:
            reason = f"planned target {depth_m * 1e3:.0f} mm inside the head model: refused"
            T = None
        if T is None:
            moving = self.mode in ("track", "contact", "approach")
            if self.T_head_coil is not None or moving:
                self.T_head_coil, self.target_reference_ns = None, None
                if moving:
                    self.mode, self.path, self._rejoining = "hold", None, None
                self._event("no_target", "hold", reason or "no registration in use", t_now_ns)
            return self._end()
        if (
            self.T_head_coil is None
            or reference_stamp_ns != self.target_reference_ns
            or not np.array_equal(T, self.T_head_coil)
        ):
            self.T_head_coil = T
            self.target_stamp_ns = stamp_ns
            self.target_reference_ns = reference_stamp_ns
            self._out.target_changed = True
            log.info("event=planned_target reference=%d", reference_stamp_ns)
        return self._end()

    def on_head_pose(self, pose: HeadSample, t_now_ns: int, coil: CoilPose | None) -> Output:
        """A head pose; in a pose-driven mode, the goal for it."""
        self._begin(coil)
        if pose.frame_id != self.settings.camera_frame_id:
            raise ValueError(
                f"head pose in frame {pose.frame_id!r}, expected "
                f"{self.settings.camera_frame_id!r}: ignored"
            )
        if self.latest is not None and pose.reference_stamp_ns != self.latest.reference_stamp_ns:
            # A new head frame H: poses of the old one say nothing about this one's velocity.
            self.history = PoseHistory(int(self.settings.history_s * 1e9))
        previous = self.history.newest()
        self.speed_verdict = None
        if pose.tracking:
            T = pose.T_cam_head
            if previous is not None and pose.stamp_ns > previous[0]:
                s = self.settings
                self.speed_verdict = safety.gate_speed(
                    previous[1],
                    previous[0],
                    T,
                    pose.stamp_ns,
                    s.max_head_speed_m_s,
                    np.radians(s.max_head_speed_deg_s),
                )
            self.history.append(pose.stamp_ns, T)
            close = previous is not None and (
                pose.stamp_ns - previous[0] <= self.settings.predict_max_gap_ms * 1e6
            )
            steady = close and self.speed_verdict is None
            self._steady = self._steady + 1 if steady else 1
        else:
            self._steady = 0
        self.latest = pose
        handler = self._POSE_MODES.get(self.mode)
        if handler is not None and not self.estop:
            getattr(self, handler)(t_now_ns)
        return self._end()

    def on_tick(self, dt_s: float, t_now_ns: int, coil: CoilPose | None) -> Output:
        """A clock tick ``dt_s`` (s) after the last: staleness, and the tick-driven modes."""
        self._begin(coil)
        if self.mode in self._POSE_MODES and not self.estop and self.latest is not None:
            # No pose at all (a camera or tracker that stopped) must be said, not only held.
            age_ns = t_now_ns - self.latest.stamp_ns
            if age_ns > self.settings.max_pose_age_ms * 1e6:
                verdict = Verdict("stale", f"no head pose for {age_ns / 1e6:.0f} ms")
                if self._announce(verdict, t_now_ns) and self.mode == "contact":
                    self._retract_from(verdict, t_now_ns)  # pressed on a head not seen
        handler = self._TICK_MODES.get(self.mode)
        if handler is not None and not self.estop:
            getattr(self, handler)(dt_s, t_now_ns)
        self._force_tick(dt_s, t_now_ns)
        return self._end()

    def _tracking_mode(self) -> str:
        return "contact" if self.settings.target_mode == "contact" else "track"

    def refuse(self, verdict: Verdict, t_now_ns: int) -> Output:
        """Announce an input refused before it reached the logic (e.g. ``invalid``)."""
        self._begin(None)
        self._announce(verdict, t_now_ns)
        return self._end()

    # ----------------------------------------------------------------- modes
    def _track(self, t_now_ns: int) -> None:
        self._send(self._with_offset(self.T_head_coil), "track", t_now_ns)

    # ----------------------------------------------------------------- teach
    def _teach(self, stamp: int, T_base_coil: np.ndarray | None, t_now_ns: int) -> None:
        s = self.settings
        if self.T_base_cam is None:
            return self._announce(Verdict("no_calibration", "cannot teach"), t_now_ns)
        found = self.history.nearest(stamp)
        if found is None or abs(found[0] - stamp) > s.teach_max_offset_ms * 1e6:
            return self._announce(Verdict("stale", "no head pose near the teach stamp"), t_now_ns)
        if T_base_coil is None:
            T_base_coil = self._coil_pose(t_now_ns)
            if T_base_coil is None:
                return self._announce(Verdict("stale", "no fresh coil pose"), t_now_ns)
        T_cam_head = found[1]
        if s.teach_window_ms > 0:
            window = self.history.between(
                stamp - int(s.teach_window_ms * 1e6),
                stamp + int(s.teach_max_offset_ms * 1e6),
                int(s.predict_max_gap_ms * 1e6),
            )
            if len(window) >= 3:
                T_cam_head = fit_pose(
                    np.array([t for t, _ in window]), np.stack([T for _, T in window]), stamp
                )
        T_head_coil = goal.teach_target(self.T_base_cam, T_cam_head, T_base_coil)
        depth_m = -float(self.head.distance_m(T_head_coil[None, :3, 3])[0])
        if depth_m > s.max_target_depth_m:
            return self._announce(
                Verdict(
                    "proximity",
                    f"target refused: {depth_m * 1e3:.0f} mm inside the head model "
                    f"(at most {s.max_target_depth_m * 1e3:.0f} mm)",
                ),
                t_now_ns,
            )
        self.T_head_coil = T_head_coil
        self.target_stamp_ns = stamp
        self.target_reference_ns = self.latest.reference_stamp_ns if self.latest else None
        self._out.target_changed = True
        log.info("event=target_taught offset_ms=%.1f", (found[0] - stamp) / 1e6)

    # ----------------------------------------------------------------- goals sent
    def _send(self, T_head_coil: np.ndarray | None, mode: str, t_now_ns: int) -> bool:
        T_base_coil, verdict = self.goal_for(T_head_coil, t_now_ns)
        if verdict is not None:
            new = self._announce(verdict, t_now_ns)
            if mode in self._POSE_MODES and (
                (new and self._retracts(verdict)) or self._closing_in(t_now_ns)
            ):
                self._retract_from(verdict, t_now_ns)
            elif mode == "track" and self._rejoins(verdict):
                self._rejoining = (
                    f"{verdict.detail} after {self._step_after_pause_ms:.0f} ms without a goal"
                )
                self.mode, self.path = "approach", None
            elif mode in self._TICK_MODES and verdict.kind == "step":
                # The path's next pose jumped from the last goal: the head estimate moved
                # (a wrong registration corrected, a new frame). Catching up with it by the
                # speed limit would go straight in the base frame, off the planned path (it
                # once cut into the head); the path is planned again from the coil instead.
                self.path = None
            return False
        pose = self.latest
        self._out.goals.append(
            Goal(
                T_base_coil,
                {"retreat": "retract", "contact": "track"}.get(mode, mode),
                pose.stamp_ns,
                pose.source_stamp_ns,
            )
        )
        self.goals += 1
        self.last_goal, self._goal_dz_m = (t_now_ns, T_base_coil), self.force.dz_m
        self._announce(None, t_now_ns)
        return True

    def _retract(self, t_now_ns: int) -> None:
        """One goal backed off along the coil axis from the last goal; then hold."""
        if self.last_goal is None:
            return
        T = self.last_goal[1].copy()
        T[:3, 3] -= self.settings.retract_distance_m * T[:3, 2]
        stamp = self.latest.stamp_ns if self.latest is not None else t_now_ns
        self._out.goals.append(Goal(T, "retract", max(stamp, t_now_ns - 1)))
        self.mode, self.last_goal, self._goal_dz_m = "hold", (t_now_ns, T), self.force.dz_m
        self._rejoining = None

    # ----------------------------------------------------------------- output
    def _begin(self, coil: CoilPose | None) -> None:
        self._out, self._coil = Output(), coil

    def _end(self) -> Output:
        out, self._out, self._coil = self._out, Output(), None
        return out

    def _announce(self, verdict: Verdict | None, t_now_ns: int) -> bool:
        """Pass a verdict through the latch; add the event if it is a transition."""
        action = "retract" if (verdict and self._retracts(verdict)) else "hold"
        transition = self.latch.update(verdict, action)
        if transition is None:
            return False
        self._event(transition.kind, transition.action, transition.detail, t_now_ns)
        return True

    def _event(self, kind: str, action: str, detail: str, t_now_ns: int) -> None:
        log.info("event=safety kind=%s action=%s detail=%r", kind, action, detail)
        self._out.events.append(Event(kind, action, detail[:512], t_now_ns))
