"""Robot-world/hand-eye calibration: solve M_i X = Y N_i for flange->marker and base->camera.

Conventions (frames as in docs/design.md#frames-and-transforms, translations in metres):

- ``M`` (n, 4, 4): ``T_base_flange`` from the robot's kinematics, one per pose.
- ``N`` (n, 4, 4): ``T_cam_marker`` from the marker pose estimate, same poses.
- ``X`` (4, 4): ``T_flange_marker``, the board on the flange.
- ``Y`` (4, 4): ``T_base_cam``, the camera in the robot base.

Both sides of ``M_i X = Y N_i`` are ``T_base_marker``.

``qr24`` is the linear 24-unknown least squares of Ernst et al. (2012), "Non-orthogonal tool/flange
and robot/world calibration", Int. J. Med. Robot. Comput. Assist. Surg. 8(4). ``calibrate`` starts
from it and refines X and Y by maximum likelihood for camera-side noise: the residual of pose i
is the marker pose predicted by ``Y^-1 M_i X`` against the measured ``N_i``, in the camera frame,
where the board fit's error lives (much larger along the optical axis than across the image),
weighted by that error's covariance (the board fit's own where given, else estimated from the
residuals); gross outlier poses are found by their Mahalanobis distance and left out. The
calibration is fitted on every (inlier) pose; the held-out error comes from k-fold refits.
Near-rigid input (rotations printed with a few digits) is projected onto SO(3); inputs that
cannot give a sound answer raise ValueError saying why, rather than returning a bad matrix.

One module a job: ``checks`` (the input and the pose set), ``qr24`` (the closed form),
``residuals`` (errors, the camera-frame residual and its Jacobian), ``noise`` (the marker pose's
error covariance, whitening, outliers), ``refine`` (the maximum-likelihood fit), ``solve``
(:func:`calibrate`, :class:`HandEyeResult`, :func:`warn_narrow`), ``opencv`` (benchmark peers).
The names callers use are importable from the package itself.
"""

from tmsbot.services.calibrator.handeye.checks import (
    NEAR_RIGID_TOL,
    PoseSpread,
    pose_spread,
    project_near_rigid,
    rotation_axis_mismatch,
    screw_mismatch,
)
from tmsbot.services.calibrator.handeye.noise import OUTLIER_CHI2
from tmsbot.services.calibrator.handeye.opencv import opencv_hand_eye, opencv_robot_world
from tmsbot.services.calibrator.handeye.qr24 import qr24
from tmsbot.services.calibrator.handeye.residuals import camera_residuals, pose_errors, rss
from tmsbot.services.calibrator.handeye.solve import HandEyeResult, calibrate, warn_narrow

__all__ = [
    "NEAR_RIGID_TOL",
    "OUTLIER_CHI2",
    "HandEyeResult",
    "PoseSpread",
    "calibrate",
    "camera_residuals",
    "opencv_hand_eye",
    "opencv_robot_world",
    "pose_errors",
    "pose_spread",
    "project_near_rigid",
    "qr24",
    "rotation_axis_mismatch",
    "rss",
    "screw_mismatch",
    "warn_narrow",
]
