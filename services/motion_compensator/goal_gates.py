"""The compensator's goal for the newest head pose through its gates, in order (the
compensator's module docstring lists them), limited to the coil speed; and the refusals that
back the coil off or start a re-approach."""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import invert
from tmsbot.services.motion_compensator import goal, safety
from tmsbot.services.motion_compensator.predict import Velocity, predict
from tmsbot.services.safety_types import Verdict


class GoalGates:
    """The gates of :class:`~tmsbot.services.motion_compensator.compensator.Compensator`, one
    part of it: they read the state its ``__init__`` sets (settings, calibration, target,
    newest head pose, last goal, force loop) and the coil pose given with the input."""

    def _inputs_verdict(self, need_target: bool = True) -> Verdict | None:
        if self.T_base_cam is None:
            return Verdict("no_calibration", "no T_base_cam yet")
        if need_target and self.T_head_coil is None:
            return Verdict("no_target", "no target taught or set")
        if self.latest is None:
            return Verdict("lost", "no head pose yet")
        return None

    def _pose_verdict(self, t_now_ns: int) -> Verdict | None:
        pose, max_age_ns = self.latest, int(self.settings.max_pose_age_ms * 1e6)
        if pose.camera_moved:
            # No system we compare with sees this: they would follow the apparent head motion.
            return Verdict(
                "camera_moved",
                "the camera moved (the room moved against its reference): holding; re-check "
                "the calibration (it holds again only if the camera returns)",
            )
        taught_in = self.target_reference_ns
        if taught_in is not None and pose.reference_stamp_ns != taught_in:
            return Verdict(
                "lost", "the head reference changed since the target was taught: teach again"
            )
        return (
            safety.gate_lost(pose.state)
            or safety.gate_age(pose.stamp_ns, t_now_ns, max_age_ns)
            or self.speed_verdict
        )

    def goal_for(
        self, T_head_coil: np.ndarray | None, t_now_ns: int
    ) -> tuple[np.ndarray | None, Verdict | None]:
        """(T_base_coil, None) for the newest head pose, or (None, Verdict) when a gate refuses.

        ``T_head_coil`` (4, 4) is the coil in the head frame to reach (the target while
        tracking, a path's point while approaching).
        """
        s = self.settings
        verdict = self._inputs_verdict(T_head_coil is None) or self._pose_verdict(t_now_ns)
        if verdict is not None:
            return None, verdict
        pose = self.latest
        T_cam_head = pose.T_cam_head
        T_cam_head_ahead = T_cam_head
        if s.predict:
            source_ns = pose.source_stamp_ns or pose.stamp_ns
            horizon_s = (t_now_ns - source_ns) * 1e-9 + s.downstream_delay_ms * 1e-3
            horizon_s = min(max(horizon_s, 0.0), s.max_predict_ms * 1e-3)
            if s.predict_velocity == "tracker" and pose.velocity_cam is not None:
                v = pose.velocity_cam
                velocity = Velocity(linear_m_s=v[3:], angular_rad_s=v[:3], span_s=0.0)
            else:
                window, gap_ns = s.predict_window, int(s.predict_max_gap_ms * 1e6)
                velocity = self.history.velocity(window, gap_ns)
            T_cam_head_ahead = predict(T_cam_head, velocity, horizon_s)
        T_base_coil = goal.coil_goal(self.T_base_cam, T_cam_head_ahead, T_head_coil)
        verdict = safety.gate_workspace(T_base_coil, self.lower, self.upper)
        if verdict is None:
            # Proximity against the head as measured: a prediction (or a path) that would
            # push the coil deeper than the target into the current head is refused.
            T_head_base = invert(self.T_base_cam @ T_cam_head)
            T_head_goal = T_head_base @ T_base_coil
            reference = safety.proximity_reference_m(
                self.head, self.T_head_coil if self.T_head_coil is not None else T_head_coil,
                s.min_clearance_m,
            ) - max(self.force.dz_m, 0.0)  # fmt: skip
            T_base_coil_now = self._coil_pose(t_now_ns)
            from_m = None
            if T_base_coil_now is not None:
                T_head_coil_now = T_head_base @ T_base_coil_now
                from_m = self.head.point_distance_m(T_head_coil_now[:3, 3])
            verdict = safety.gate_proximity(
                T_head_goal, self.head, reference, s.proximity_tolerance_m, from_m
            )
        if verdict is None:
            verdict = self._step_verdict(T_base_coil, t_now_ns)
        if verdict is not None:
            return None, verdict
        return self._speed_limited(T_base_coil, t_now_ns), None

    def _speed_limited(self, T_base_coil: np.ndarray, t_now_ns: int) -> np.ndarray:
        """The goal, no faster than the coil speed limit from the last goal (or the coil)."""
        s = self.settings
        if self.last_goal is not None and (
            t_now_ns - self.last_goal[0] <= s.step_reference_max_age_ms * 1e6
        ):
            reference = self.last_goal[1]
            # One frame's worth at most: after a pause the catch-up stays at the speed limit.
            dt_s = min(max((t_now_ns - self.last_goal[0]) * 1e-9, 1.0 / 30.0), 0.05)
        else:
            reference, dt_s = self._coil_pose(t_now_ns), 1.0 / 30.0
        if reference is None:
            return T_base_coil
        return safety.limit_step(
            reference,
            T_base_coil,
            s.max_goal_speed_m_s * dt_s,
            np.radians(s.max_goal_speed_deg_s) * dt_s,
        )

    def _step_verdict(self, T_base_coil: np.ndarray, t_now_ns: int) -> Verdict | None:
        s = self.settings
        reference, elapsed_s = None, 0.0
        if self.last_goal is not None:
            elapsed_s = (t_now_ns - self.last_goal[0]) * 1e-9
            if elapsed_s <= s.step_reference_max_age_ms * 1e-3:
                reference = self.last_goal[1]
        self._step_after_pause_ms = None
        if reference is None:
            reference, elapsed_s = self._coil_pose(t_now_ns), 0.0
            if reference is not None and self.last_goal is not None:
                self._step_after_pause_ms = (t_now_ns - self.last_goal[0]) * 1e-6
        if reference is None:
            return None  # nothing to compare with; the ik-solver's joint-step gate still holds
        shift_m = self.force.dz_m - self._goal_dz_m
        if shift_m != 0.0:
            # The force loop's own axial move since that goal is no jump (the speed limit
            # paces it). Counted as one, a release to hover during a gap in the head poses
            # (a goal 10 mm from the coil, the last goal over 500 ms old) was refused for
            # good: the coil stayed pressed while the head moved on (a demo at load 18).
            reference = reference.copy()
            reference[:3, 3] += shift_m * reference[:3, 2]
        return safety.gate_step(
            reference,
            T_base_coil,
            s.max_step_m + s.max_head_speed_m_s * elapsed_s,
            np.radians(s.max_step_deg + s.max_head_speed_deg_s * elapsed_s),
        )

    def _closing_in(self, t_now_ns: int) -> bool:
        """While holding: is the measured head closer to the coil than the target allows?

        A held coil stays still; a head that keeps moving (too fast to follow, say) may come
        into it. Measured with the newest tracked pose and the coil's own pose.
        """
        s = self.settings
        pose = self.latest
        if not s.retract_when_closer or self.T_head_coil is None or self.T_base_cam is None:
            return False
        if pose is None or not pose.tracking:
            return False
        T_base_coil = self._coil_pose(t_now_ns)
        if T_base_coil is None:
            return False
        T_head_coil_now = invert(self.T_base_cam @ pose.T_cam_head) @ T_base_coil
        reference = safety.proximity_reference_m(self.head, self.T_head_coil, s.min_clearance_m)
        reference -= max(self.force.dz_m, 0.0)  # in contact the coil is meant to be deeper
        if (
            self.target_reference_ns is not None
            and pose.reference_stamp_ns != self.target_reference_ns
        ):
            # A new head frame (the tracker restarted): the taught target's depth was measured
            # in the old one, and the new frame's origin sits a few mm elsewhere on the same
            # head. Compared with it, a held coil looked "closer" by that shift alone: 3 of 6
            # head-tracker restarts in the fault suite retracted for it (jumps up to 3.7 mm).
            # The bar is the coil's own clearance at the new frame's first pose instead: a
            # head that then comes into the held coil still backs it off.
            clearance_m = self.head.point_distance_m(T_head_coil_now[:3, 3])
            if self._closing_bar is None or self._closing_bar[0] != pose.reference_stamp_ns:
                self._closing_bar = (pose.reference_stamp_ns, min(reference, clearance_m))
            reference = self._closing_bar[1]
        return (
            safety.gate_proximity(T_head_coil_now, self.head, reference, s.retract_margin_m)
            is not None
        )

    def _rejoins(self, verdict: Verdict) -> bool:
        """Whether a refusal while tracking starts a re-approach: a step from the held coil
        after a pause, with ``resume=auto``. A jump between two goals in quick succession
        (a calibration that moved, a glitch) stays a hold: only a pause lets the head move
        on while the coil stood still."""
        return (
            verdict.kind == "step"
            and self.settings.resume == "auto"
            and self._step_after_pause_ms is not None
        )

    def _retracts(self, verdict: Verdict) -> bool:
        """Whether this refusal backs the coil off (else the arm only holds where it is)."""
        s = self.settings
        # In contact the coil is pressed into the scalp: held there while the head goes on
        # (too fast to follow, say), the head presses it. In the fault suite a head at
        # 111 deg/s, held at 3 N, went to 17 N in 50 ms: faster than the force limit can
        # act (a reading, a goal, the arm), so the arm's own stop came first.
        return s.retract_on_hold or verdict.kind in s.retract_on_kinds or self.mode == "contact"

    def _coil_pose(self, t_now_ns: int) -> np.ndarray | None:
        coil = self._coil
        if coil is None or t_now_ns - coil.stamp_ns > self.settings.max_coil_pose_age_ms * 1e6:
            return None
        return coil.T_base_coil
