"""The compensator's contact session: the force loop's readings, faults, limit retracts and
automatic re-arms within their budget (the compensator's module docstring, ``contact``)."""

from __future__ import annotations

import logging

import numpy as np

from tmsbot.services.motion_compensator.compensator_io import CoilPose, Output
from tmsbot.services.safety_types import Verdict

log = logging.getLogger("tmsbot.motion_compensator")


class ContactSession:
    """The contact mode of :class:`~tmsbot.services.motion_compensator.compensator.Compensator`,
    one part of it: the force loop's state beside the modes' (``force``, ``force_latch``, the
    re-arm budget), read and set as its ``__init__`` made them."""

    def on_wrench(
        self, stamp_ns: int, wrench_flange: np.ndarray, t_now_ns: int, coil: CoilPose | None
    ) -> Output:
        """A flange F/T reading (6,): force N, torque N m, flange frame, bias not removed.

        In ``contact`` mode it moves the force loop's axial offset; a force above the limit
        backs the coil off and holds, a reading not to be trusted returns it to hover."""
        self._begin(coil)
        result = self.force.on_reading(stamp_ns, wrench_flange)
        reason, verdict = result if result is not None else (None, None)
        if reason == "limit" and not self.estop:
            # Once per excursion above the limit: back off along the axis from the last goal.
            if not self._over_limit:
                self._force_announce(verdict, "retract", t_now_ns)
                self._retract(t_now_ns)
                self.force.reset()
                self._goal_dz_m, self._rearming = 0.0, None
                if self._may_rearm(t_now_ns, verdict.detail):
                    self._reapproach_ns = t_now_ns + int(self.settings.force_reapproach_s * 1e9)
            self._over_limit = True
            return self._end()
        if reason is None:
            self._over_limit = False  # a fault reading says nothing of the force
        if reason == "fault" and self.force.state == "engaged" and not self.estop:
            self._force_fault(verdict, t_now_ns)
        return self._end()

    def _force_tick(self, dt_s: float, t_now_ns: int) -> None:
        """A clock tick for the force loop: its release paced, its wrench's age checked, the
        loop engaged once zeroed, a re-approach after a force-limit retract."""
        self.force.step_release(dt_s)
        if self.mode == "contact" and not self.estop:
            if self.force.state == "engaged":
                verdict = self.force.check_age(t_now_ns)
                if verdict is not None:
                    self._force_fault(verdict, t_now_ns, budgeted=False)
            elif self.force.state == "idle":
                verdict = self.force.engage(t_now_ns)
                if verdict is None and self._rearming is not None:
                    self.force_latch.active = None
                    self._event(
                        "force", "resume",
                        f"contact again after: {self._rearming}; F/T re-zeroed in free air",
                        t_now_ns,
                    )  # fmt: skip
                    self._rearming = None
                else:
                    self._force_announce(verdict, "hold", t_now_ns)
        elif self.mode == "hold" and self._reapproach_ns is not None and not self.estop:
            self._reapproach(t_now_ns)

    def _force_fault(self, verdict: Verdict, t_now_ns: int, budgeted: bool = True) -> None:
        """Stop the force loop; the coil returns to hover and keeps tracking there. Contact
        mode stays: back at hover the loop zeroes on fresh free-air readings and engages
        again; past the re-arm budget (a sensor fault; a stale wrench, the link's, is not
        counted: a starved machine went stale 4 times in 6 s) the mode is ``track``."""
        self._force_announce(verdict, "retract", t_now_ns)
        self.force.release()
        if self.mode == "contact":
            if not budgeted or self._may_rearm(t_now_ns, verdict.detail):
                self._rearming = verdict.detail
            else:
                self.mode, self._rearming = "track", None
        log.warning("event=force_loop_stopped detail=%r", verdict.detail)

    def _may_rearm(self, t_now_ns: int, why: str) -> bool:
        """Whether one more automatic re-arm fits the budget (and count it); else announce
        that contact waits for the operator."""
        s = self.settings
        window_ns = int(s.force_rearm_window_s * 1e9)
        while self._rearms and t_now_ns - self._rearms[0] > window_ns:
            self._rearms.popleft()
        if len(self._rearms) >= s.force_max_rearms:
            self._event(
                "force", "hold",
                f"{len(self._rearms)} automatic re-arms within {s.force_rearm_window_s:g} s "
                f"(last: {why}): contact waits for the operator's request",
                t_now_ns,
            )  # fmt: skip
            return False
        self._rearms.append(t_now_ns)
        return True

    def _reapproach(self, t_now_ns: int) -> None:
        """After a force-limit retract: once ``force_reapproach_s`` has passed and a fresh
        reading says the coil is off the scalp, approach the target again (contact follows)."""
        if t_now_ns < self._reapproach_ns:
            return
        last = self.force.last
        if self.force.check_age(t_now_ns) is not None or last is None:
            return
        if self._inputs_verdict() or self._pose_verdict(t_now_ns):
            return  # the head is not followed yet (lost, stale, too fast)
        if self.force.bias is not None and last[1] > 0.5 * self.settings.contact_force_n:
            return  # still pushed: the head is against the coil
        self._reapproach_ns = None
        self.mode, self.path = "approach", None
        self.force_latch.active = None
        self._event("force", "resume", "off the scalp and the head followed again: approaching "
                    "the scalp", t_now_ns)  # fmt: skip

    def _force_announce(self, verdict: Verdict | None, action: str, t_now_ns: int) -> None:
        """A force verdict through the force loop's latch (an event per transition); a
        retract is always announced, even repeated."""
        if verdict is not None and action == "retract":
            self.force_latch.active = None
        transition = self.force_latch.update(verdict, action)
        if transition is not None:
            self._event(transition.kind, transition.action, transition.detail, t_now_ns)

    def _contact(self, t_now_ns: int) -> None:
        if self.force.state == "engaged":
            self._force_announce(None, "resume", t_now_ns)
        self._send(self._with_offset(self.T_head_coil), "contact", t_now_ns)

    def _with_offset(self, T_head_coil: np.ndarray | None) -> np.ndarray | None:
        """The target moved along its own z by the force loop's offset (0 in hover)."""
        if T_head_coil is None or self.force.dz_m == 0.0:
            return T_head_coil
        T = T_head_coil.copy()
        T[:3, 3] += self.force.dz_m * T[:3, 2]
        return T

    def _retract_from(self, verdict: Verdict, t_now_ns: int) -> None:
        """:meth:`_retract`; in contact the force loop also starts again from hover, after
        an approach once the head may be followed again (within the re-arm budget)."""
        in_contact = self.mode == "contact"
        self._retract(t_now_ns)
        if in_contact:
            self.force.reset()
            self._goal_dz_m, self._rearming = 0.0, None
            if self._may_rearm(t_now_ns, verdict.detail):
                self._reapproach_ns = t_now_ns + int(self.settings.force_reapproach_s * 1e9)
