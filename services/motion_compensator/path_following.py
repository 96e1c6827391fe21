"""The compensator's approach and retreat: a head-relative path planned from the coil's pose
(:mod:`approach`: the approach, the retreat, a re-approach after a pause) and followed one goal
a tick, while the gates pass, to the mode that follows it."""

from __future__ import annotations

import logging

import numpy as np

from tmsbot.schemas.geometry import invert
from tmsbot.services.motion_compensator import approach
from tmsbot.services.safety_types import Verdict

log = logging.getLogger("tmsbot.motion_compensator")


class PathFollowing:
    """The path modes of :class:`~tmsbot.services.motion_compensator.compensator.Compensator`,
    one part of it: they read and set the path, its clock and the mode its ``__init__`` made."""

    def _follow_path(self, dt_s: float, t_now_ns: int) -> None:
        if self.path is None and not self._plan(t_now_ns):
            return
        if self._send(self.path.pose_at(self.path_t_s), self.mode, t_now_ns):
            self.path_t_s += dt_s
            if self.path_t_s >= self.path.duration_s + dt_s:
                done = self.settings.after_approach if self.mode == "approach" else "hold"
                if self._rejoining is not None:
                    done, self._rejoining = "track", None  # a re-approach resumes tracking
                done = self._tracking_mode() if done == "track" else done
                log.info("event=path_done mode=%s next=%s", self.mode, done)
                self.mode, self.path = done, None

    def _plan(self, t_now_ns: int) -> bool:
        """Plan the approach (or retreat) from the current coil pose; False if not possible."""
        verdict = self._inputs_verdict(need_target=self.mode == "approach")
        T_base_coil = self._coil_pose(t_now_ns)
        if verdict is None and T_base_coil is None:
            verdict = Verdict("stale", "no fresh coil pose to plan from")
        if verdict is None:
            verdict = self._pose_verdict(t_now_ns)
        if verdict is not None:
            self._announce(verdict, t_now_ns)
            return False
        if self._steady < self.settings.plan_steady_poses:
            return False  # a moment: the head pose to plan in must be a steady one
        T_head_start = invert(self.T_base_cam @ self.latest.T_cam_head) @ T_base_coil
        s = self.settings
        try:
            if self.mode == "approach" and self._rejoining is not None:
                self.path, direct = approach.plan_rejoin(
                    T_head_start, self.T_head_coil, self.head, s.approach_margin_m,
                    s.approach_standoff_m, self.limits, s.rejoin_max_dip_m,
                )  # fmt: skip
                start_m = float(np.linalg.norm(T_head_start[:3, 3] - self.T_head_coil[:3, 3]))
                self.latch.active = None  # this event is the resume; the path's goals say none
                self._event(
                    "resume", "resume",
                    f"re-approach after a step hold ({self._rejoining}): "
                    f"{'straight' if direct else 'round by the standoff'}, "
                    f"{start_m * 1e3:.1f} mm from the target, {self.path.duration_s:.2f} s",
                    t_now_ns,
                )  # fmt: skip
            elif self.mode == "approach":
                self.path = approach.plan_approach(
                    T_head_start, self.T_head_coil, self.head, s.approach_margin_m,
                    s.approach_standoff_m, self.limits,
                )  # fmt: skip
            else:
                self.path = approach.plan_retreat(
                    T_head_start, self.head, s.approach_margin_m, s.approach_standoff_m,
                    self.limits,
                )  # fmt: skip
        except ValueError as error:
            self._announce(Verdict("proximity", f"no path: {error}"[:200]), t_now_ns)
            self.mode, self._rejoining = "hold", None
            return False
        self.path_t_s = 0.0
        self.last_goal, self._goal_dz_m = (t_now_ns, T_base_coil), self.force.dz_m
        log.info("event=path_planned mode=%s duration_s=%.2f", self.mode, self.path.duration_s)
        return True
