"""ik-solver wiring: coil goals + joint state in, one joint command per goal out.

Latest goal wins: goals are stream subscriptions, so a goal that arrives while another is being
solved replaces any older one still waiting. A stale goal, a stale or missing joint state, or a
goal with no acceptable solution is answered with a typed non-"ok" command, which every consumer
treats as *hold*.
"""

from __future__ import annotations

import asyncio
import logging

import numpy as np

from tmsbot import robot
from tmsbot.schemas import CoilGoal, JointCommand, JointState, Pose, now_ns
from tmsbot.schemas.geometry import check_transform, invert
from tmsbot.services.ik_solver.config import IkSolverSettings
from tmsbot.services.service import Service

log = logging.getLogger("tmsbot.ik_solver")

GOAL_KEYS = ("motion_compensator/goal", "calibrator/goal")


class IkSolverService(Service):
    name = "ik-solver"
    Settings = IkSolverSettings

    def __init__(self, settings: IkSolverSettings, bus) -> None:
        super().__init__(settings, bus)
        self.counts = {"ok": 0, "hold": 0, "unreachable": 0, "singular": 0, "limits": 0}
        self._limits = np.asarray(settings.joint_limits_rad, dtype=float)
        self._weights = np.asarray(settings.weights, dtype=float)
        #: ((position, orientation) of the goals' T_flange_coil, its inverse (4, 4)).
        self._tool: tuple[tuple, np.ndarray] | None = None

    async def run(self) -> None:
        self.state_sub = self.bus.subscribe("robot_driver/joint_state", JointState, wake=False)
        self.pub = self.bus.publisher("ik_solver/joint_command", JointCommand)
        await asyncio.gather(
            *(self._serve(name, self.bus.subscribe(name, CoilGoal)) for name in GOAL_KEYS)
        )

    async def _serve(self, name: str, sub) -> None:
        source = name.split("/")[0]
        async for goal in sub:
            command = self.answer(goal, source, self.state_sub.peek(), now_ns())
            self.counts[command.status] += 1
            self.pub.put(command)

    def answer(
        self, goal: CoilGoal, source: str, state: JointState | None, t_now_ns: int
    ) -> JointCommand:
        """The command for one goal, given the newest joint state (pure apart from the seq)."""
        s = self.settings

        def reply(status: str, q=None, detail: str = "") -> JointCommand:
            return JointCommand(
                header=self.pub.header(
                    stamp_ns=goal.header.stamp_ns,
                    frame_id="joints",
                    source_stamp_ns=goal.header.source_stamp_ns,
                ),
                model=s.model,
                status=status,
                position_rad=None if q is None else tuple(q.tolist()),
                goal_seq=goal.header.seq,
                goal_source=source,
                detail=detail,
            )

        if goal.header.frame_id != "base":
            return reply("hold", detail=f"goal in frame {goal.header.frame_id!r}, not 'base'")
        goal_age_ms = (t_now_ns - goal.header.stamp_ns) / 1e6
        if goal_age_ms > s.max_goal_age_ms:
            return reply("hold", detail=f"stale goal: {goal_age_ms:.0f} ms old")
        if state is None:
            return reply("hold", detail="no joint state yet")
        state_age_ms = (t_now_ns - state.header.stamp_ns) / 1e6
        if state_age_ms > s.max_state_age_ms:
            return reply("hold", detail=f"stale joint state: {state_age_ms:.0f} ms old")
        q_current = np.asarray(state.position_rad)
        T_base_flange = goal.T_base_coil.to_matrix() @ self._T_coil_flange(goal.T_flange_coil)
        # One solve gives both the nearest solution and whether there was any.
        q, n_solutions = robot.solve_nearest(
            T_base_flange, q_current, s.model, weights=self._weights, joint_limits=self._limits
        )
        if n_solutions == 0:
            return reply("unreachable", detail="no inverse kinematics solution")
        if q is None:
            return reply("limits", detail="every solution breaks a joint limit")
        if abs(np.sin(q[4])) < s.wrist_singularity_sin:
            return reply("singular", detail=f"wrist singularity: q5 = {q[4]:.3f} rad")
        step = float(np.abs(q - q_current).max())
        max_step = s.max_calibration_step_rad if goal.mode == "calibrate" else s.max_joint_step_rad
        if step > max_step:
            return reply("hold", detail=f"nearest solution is {step:.2f} rad away (a flip)")
        return reply("ok", q)

    def _T_coil_flange(self, T_flange_coil: Pose) -> np.ndarray:
        """``inv(T_flange_coil)`` (4, 4), checked rigid; kept while the goals' tool offset (a
        constant of the compensator's settings) stays the same, not rebuilt per goal."""
        key = (T_flange_coil.position_m, T_flange_coil.orientation_xyzw)
        if self._tool is None or self._tool[0] != key:
            T = check_transform(T_flange_coil.to_matrix(), "T_flange_tool")
            self._tool = (key, invert(T))
        return self._tool[1]

    def detail(self) -> dict[str, str]:
        return {k: str(v) for k, v in self.counts.items()}
