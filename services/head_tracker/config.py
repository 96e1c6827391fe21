"""Settings of the head-tracker service (env prefix ``TMSBOT_HEAD_TRACKER_``).

The service's own thresholds plus the tracker's main ones; everything else keeps the defaults
of ``tracker.TrackerSettings`` and its stage settings.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class HeadTrackerSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TMSBOT_HEAD_TRACKER_", extra="forbid")

    #: A frame older than this (now - header.stamp_ns) when taken up is dropped, never tracked.
    max_frame_age_ms: float = Field(default=100.0, gt=0)
    #: Drop the coil's points from the head cloud: a box in the coil frame (x0, x1, y0, y1,
    #: z0, z1; m), placed by robot_driver/coil_pose and the calibration's T_base_cam. Default:
    #: the figure-of-eight coil (wings +-72 mm along y, handle toward -x, body -15..0 mm and
    #: its mount behind it) plus 8-10 mm; it ends 4 mm in front of the face, short of a scalp
    #: 5 mm away.
    exclude_coil: bool = True
    coil_box_m: tuple[float, float, float, float, float, float] = (
        -0.20, 0.045, -0.082, 0.082, -0.09, 0.004,
    )  # fmt: skip
    #: The arm's links too (robot_driver/joint_state): capsules of this radius (m) on their
    #: centre lines from the upper arm to the flange (tmsbot.robot.link_segments; a UR5's links
    #: are 45-60 mm thick; 0 = off). An IK branch can put the elbow beside the head.
    arm_link_radius_m: float = Field(default=0.07, ge=0, le=0.2)
    #: How long to wait for the calibrator's queryable at start (s).
    calibration_query_timeout_s: float = Field(default=2.0, gt=0)

    # tracker (tracker.TrackerSettings)
    #: Pixel stride of the live cloud (1 = every pixel).
    stride: int = Field(default=1, ge=1, le=8)
    #: Fewer live head points than this is LOST.
    min_points: int = Field(default=600, ge=10)
    #: Fraction of live points within ``icp_inlier_m`` of the reference; below it is LOST.
    min_fitness: float = Field(default=0.45, ge=0, le=1)
    #: Point-to-plane RMS residual above this is LOST (m).
    max_rmse_m: float = Field(default=0.003, gt=0)
    #: A pose change faster than these between frames is an impossible jump (LOST).
    max_speed_m_s: float = Field(default=0.5, gt=0)
    max_angular_speed_deg_s: float = Field(default=180.0, gt=0)
    #: Fitness a re-acquisition after LOST must reach.
    reacquire_min_fitness: float = Field(default=0.55, ge=0, le=1)
    #: Keep the neck, shoulders, headrest and wall out of the head's reference and live cloud
    #: (segment.py); off: every point within the head radius, as before issue 28.
    segment_body: bool = True
    #: Reference pixels and live points farther than this below the head centre are neck (m).
    jaw_below_m: float = Field(default=0.11, gt=0, le=0.2)
    #: Watch the still room for a camera that moved (camera_motion.py): TrackResult's
    #: camera_moved, when the camera's displacement shifts the head's apparent centre by more
    #: than camera_max_head_shift_mm or turns it by more than camera_max_rotation_deg.
    watch_camera: bool = True
    camera_max_head_shift_mm: float = Field(default=1.5, gt=0)
    camera_max_rotation_deg: float = Field(default=0.15, gt=0)
    # smoothing (smooth.SmoothingSettings)
    #: The head's acceleration spread the pose filter allows (white between frames): smaller
    #: smooths more, and lags more in a sudden turn. The filter's measurement spread is the
    #: registrations' own, measured over the last frames (``smooth_adaptive_noise``,
    #: jitter.py), so a clean sensor is still followed closely: with it, 30 deg/s^2 and
    #: 0.03 m/s^2 cut the error a taught coil sees at C3 on the Kinect v2 nominal profile in the
    #: clinic (tests/bench/clinic_track.py, RMS mm) 1.39 -> 1.05 (average head, seed 0, tuned
    #: on), and on rows never tuned on 1.33 -> 1.10 (default head), 1.50 -> 1.31, 1.46 -> 1.05,
    #: 1.17 -> 0.97 (long_narrow, flat_face, large_broad), 1.59 -> 1.37 (sudden turns); a
    #: 12 deg turn 1.33 -> 1.34. On the ideal sensor sudden turns stay at 0.06 mm (without the
    #: measured spread this acceleration lagged them to 0.11).
    smooth_accel_deg_s2: float = Field(default=30.0, gt=0)
    smooth_accel_m_s2: float = Field(default=0.03, gt=0)
    #: Match the filter's measurement spread to the registrations' measured one (jitter.py).
    smooth_adaptive_noise: bool = True
    # reference (reference.ReferenceSettings)
    #: Still frames averaged into the reference model.
    reference_frames: int = Field(default=8, ge=1, le=100)
    #: The head may move at most this much (mm) while the reference is built.
    reference_max_motion_mm: float = Field(default=2.0, gt=0)
    # localisation (localise.LocaliseSettings)
    min_depth_m: float = Field(default=0.4, gt=0)
    max_depth_m: float = Field(default=1.6, gt=0)
    # registration (register.RegisterSettings)
    icp_max_corr_m: float = Field(default=0.012, gt=0)
    icp_inlier_m: float = Field(default=0.005, gt=0)
    icp_max_iterations: int = Field(default=8, ge=1, le=200)
    icp_backend: Literal["projective", "open3d"] = "projective"

    def tracker_settings(self):
        """The ``tracker.TrackerSettings`` these settings describe."""
        from tmsbot.services.head_tracker.tracker import TrackerSettings

        base = TrackerSettings()
        return replace(
            base,
            stride=self.stride,
            min_points=self.min_points,
            min_fitness=self.min_fitness,
            max_rmse_m=self.max_rmse_m,
            max_speed_m_s=self.max_speed_m_s,
            max_angular_speed_rad_s=math.radians(self.max_angular_speed_deg_s),
            reacquire_min_fitness=self.reacquire_min_fitness,
            reference=replace(
                base.reference,
                n_frames=self.reference_frames,
                max_motion_mm=self.reference_max_motion_mm,
            ),
            localise=replace(base.localise, d_min_m=self.min_depth_m, d_max_m=self.max_depth_m),
            segment=replace(base.segment, enabled=self.segment_body, jaw_below_m=self.jaw_below_m),
            camera_motion=replace(
                base.camera_motion,
                enabled=self.watch_camera,
                max_head_shift_m=self.camera_max_head_shift_mm * 1e-3,
                max_rotation_deg=self.camera_max_rotation_deg,
            ),
            smoothing=replace(
                base.smoothing,
                accel_sigma_rad_s2=math.radians(self.smooth_accel_deg_s2),
                accel_sigma_m_s2=self.smooth_accel_m_s2,
                adaptive_noise=self.smooth_adaptive_noise,
            ),
            register=replace(
                base.register,
                max_corr_m=self.icp_max_corr_m,
                inlier_m=self.icp_inlier_m,
                max_iterations=self.icp_max_iterations,
                backend=self.icp_backend,
            ),
        )
