"""The compensator's chain of transforms: teaching a target in the head frame and the coil goal.

``T_base_coil = T_base_cam @ T_cam_head @ T_head_coil`` (docs/design.md#frames-and-transforms);
teaching inverts it at the moment of the teach request:
``T_head_coil = inv(T_base_cam @ T_cam_head) @ T_base_coil``.
"""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import check_transform, invert

__all__ = ["coil_goal", "teach_target"]


def teach_target(T_base_cam: np.ndarray, T_cam_head: np.ndarray, T_base_coil: np.ndarray):
    """The target ``T_head_coil`` (4, 4) that puts the coil at ``T_base_coil`` for this head pose.

    Parameters
    ----------
    T_base_cam, T_cam_head, T_base_coil : (4, 4) array_like
        Calibration, head pose at the teach stamp and coil pose to hold (metres).

    Raises
    ------
    ValueError
        If any input is not a rigid (4, 4) transform.
    """
    T_base_head = check_transform(T_base_cam, "T_base_cam") @ check_transform(
        T_cam_head, "T_cam_head"
    )
    return invert(T_base_head) @ check_transform(T_base_coil, "T_base_coil")


def coil_goal(T_base_cam: np.ndarray, T_cam_head: np.ndarray, T_head_coil: np.ndarray):
    """``T_base_coil`` (4, 4) = ``T_base_cam @ T_cam_head @ T_head_coil`` (metres).

    Raises
    ------
    ValueError
        If any input is not a rigid (4, 4) transform.
    """
    return (
        check_transform(T_base_cam, "T_base_cam")
        @ check_transform(T_cam_head, "T_cam_head")
        @ check_transform(T_head_coil, "T_head_coil")
    )
