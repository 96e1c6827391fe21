"""A knock of the simulated camera on a schedule: the camera's pose jumps once, at a set time
after the first head motion request (the demo's tracking phase), by a set shift and turn.

A real camera on a clamp can be knocked during a session; the room and the chair then move in
its image as a whole and a head tracker alone reports the head as moved (issue 28, item 5).
The simulator plays it from outside, with ``--set sim.camera_bump_at_s=S`` (and
``camera_bump_shift_mm``, ``camera_bump_turn_deg``): S seconds after the first head motion
request (``operator/request`` ``head_motion``, any profile, ``still`` too), ``T_base_cam``
becomes ``T_base_cam @ T_cam0_cam``. The knock's axes are oblique
(shift along (0.6, 0, 0.8), turn about (0.6, 0.8, 0) in the camera frame), as in
``tests/bench/seated_head.py``'s ``camera_bump``, so no single direction of the room hides it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: Unit axes of the knock in the camera frame: the shift's and the turn's.
SHIFT_AXIS = np.array([0.6, 0.0, 0.8])
TURN_AXIS = np.array([0.6, 0.8, 0.0])


def camera_knock(shift_mm: float, turn_deg: float) -> np.ndarray:
    """``T_cam0_cam`` (4, 4): the knocked camera in the camera before it, a shift of
    ``shift_mm`` (mm) along :data:`SHIFT_AXIS` and a turn of ``turn_deg`` (deg) about
    :data:`TURN_AXIS`.

    Raises
    ------
    ValueError
        For a shift or a turn that is not finite.
    """
    if not (np.isfinite(shift_mm) and np.isfinite(turn_deg)):
        raise ValueError(f"shift_mm and turn_deg must be finite, got {shift_mm}, {turn_deg}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(turn_deg) * TURN_AXIS).as_matrix()
    T[:3, 3] = 1e-3 * shift_mm * SHIFT_AXIS
    return T


class CameraBumpSchedule:
    """One knock ``after_s`` seconds after the head motion starts (``after_s`` < 0: never).

    Pure: the caller says when a motion starts (:meth:`motion_started`) and asks at each frame
    whether the knock is due (:meth:`due`), both in its own world time (s).
    """

    def __init__(self, after_s: float, shift_mm: float = 2.0, turn_deg: float = 0.2) -> None:
        self.after_s = float(after_s)
        self.T_cam0_cam = camera_knock(shift_mm, turn_deg)
        self._at_s: float | None = None
        self.done = False

    def motion_started(self, t_s: float) -> None:
        """A head motion started at world time ``t_s``: the knock is due ``after_s`` later
        (the first motion only; a knock happens once)."""
        if self.after_s >= 0.0 and self._at_s is None and not self.done:
            self._at_s = float(t_s) + self.after_s

    def due(self, t_s: float) -> np.ndarray | None:
        """``T_cam0_cam`` once, at the first call at or after the knock's time, else None."""
        if self.done or self._at_s is None or t_s < self._at_s:
            return None
        self.done = True
        return self.T_cam0_cam.copy()
