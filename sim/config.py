"""Settings of the simulator service (env prefix ``TMSBOT_SIM_``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class SimSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TMSBOT_SIM_", extra="forbid")

    model: Literal["ur3", "ur5", "ur10"] = "ur5"
    #: UR controller period: 0.008 s (CB3, 125 Hz) or 0.002 s (e-Series, 500 Hz).
    control_period_s: float = Field(default=0.008, gt=0)
    #: Controller delay in control periods between a set-point and its first effect.
    delay_cycles: int = Field(default=1, ge=0)
    max_joint_speed_rad_s: float = Field(default=3.14, gt=0)
    max_joint_acc_rad_s2: float = Field(default=20.0, gt=0)
    #: How the arm follows ``robot_driver/servo``: ``feed-forward`` (position and the
    #: set-point's velocity), ``servoj`` (positions only, as UR's servoJ with the lookahead
    #: and gain below), or ``ur-emulator``: servo messages are ignored and the arm is driven
    #: over RTDE by a ``ur_rtde`` client through an emulated controller (sim/ur_controller.py)
    #: listening on ``ur_emulator_host``.
    arm_control: Literal["feed-forward", "servoj", "ur-emulator"] = "feed-forward"
    servoj_lookahead_time_s: float = Field(default=0.05, ge=0.03, le=0.2)
    servoj_gain: float = Field(default=300.0, ge=100, le=2000)
    ur_emulator_host: str = "127.0.0.1"
    ur_emulator_series: Literal["cb3", "e-series"] = "cb3"
    #: What moves the head: ``profile`` (the motion profile sets its pose directly) or
    #: ``robot``: a rigid phantom head on a second UR arm (sim/phantom.py) that plays the
    #: profiles through servoJ, the head's truth its forward kinematics; its emulated
    #: controller serves RTDE on ``phantom_host`` (empty: not served) for a lab's joint log.
    head_mover: Literal["profile", "robot"] = "profile"
    phantom_model: Literal["ur3", "ur5"] = "ur5"
    phantom_host: str = "127.0.0.3"
    #: Ray-cast the phantom arm and the head's stem too (the camera sees them, as in a lab).
    phantom_render: bool = True
    #: Depth frame rate (Kinect v2: 30 Hz).
    fps: float = Field(default=30.0, gt=0, le=120)
    #: What is on the flange at start: the coil, the calibration board, or nothing.
    tool: Literal["coil", "board", "none"] = "coil"
    #: Head motion profile at start (still, drift, breathing, sudden_turns, random_smooth).
    profile: str = "still"
    profile_seed: int = 0
    #: Speed limits handed to the motion profiles.
    max_head_speed_m_s: float = Field(default=0.030, gt=0)
    max_head_speed_deg_s: float = Field(default=30.0, gt=0)
    #: Stimulation target on the scalp (10-20 name) and the gap kept above it (hair, EEG cap).
    target: str = "c3"
    target_gap_mm: float = Field(default=5.0, ge=0)
    #: A planned target instead (the navigator's demo): the first target of this file (any
    #: format ``tmsbot plan`` reads) mapped into the head frame by ``mri_truth_file``'s
    #: ``T_head_mri`` (sim/mri_example.py writes both), so the truth's coil error is the
    #: coil-to-plan error.
    target_file: str = ""
    mri_truth_file: str = ""
    #: Hair the camera sees and an MRI does not (sim/hair.py: 3-10 mm over the scalp where
    #: the head has hair, with holes) on a library or mesh head without face motion.
    hair: bool = False
    #: Ray-cast the arm's links too, so the arm occludes the head as a real camera sees it.
    render_robot: bool = True
    #: Depth errors: true (the simple i.i.d. model, default), false (exact depth, for
    #: debugging), or a Kinect v2 profile of sim.kinect_noise: ideal, nominal, harsh.
    noise: bool | str = True
    #: The head: "default" (head_model's), or a sim.head_library name (average, small_round,
    #: long_narrow, flat_face, large_broad) varied by head_seed.
    head: str = "default"
    head_seed: int = 0
    #: A mesh file as the head (OBJ/PLY/STL, e.g. an MRI scalp), overriding ``head``.
    head_mesh: str = ""
    head_mesh_units: Literal["auto", "m", "mm"] = "auto"
    #: Frame of the file: "head" (+x nose, +y left, +z up) or "ras" (MRI: right, anterior, up).
    head_mesh_frame: Literal["head", "ras"] = "head"
    #: Put the head frame's origin at the centre of the mesh's bounding box.
    head_mesh_recentre: bool = False
    #: Hair (IR-absorbing) coverage 0..1 on a mesh file's head.
    head_mesh_hair: float = Field(default=0.0, ge=0, le=1)
    #: What surrounds the head: empty (nothing), or clinic (sim/clinic.py: a seated torso that
    #: breathes, a neck, a chair whose headrest touches the head, walls, a door frame, a
    #: cabinet at the depth band's far edge, a cart), laid out by scene_seed.
    scene: Literal["empty", "clinic"] = "empty"
    scene_seed: int = 0
    #: What the camera casts and measures afresh each frame in the clinic: ``head``, the view
    #: within ``clinic_view_margin_m`` of the head's bounding sphere (the head, coil, headrest,
    #: shoulders and the wall behind; the static room around it from one of the first 8 whole
    #: frames of the camera's pose: 6 ms of CPU a frame instead of 17), or ``full``, the whole
    #: image every frame.
    clinic_view: Literal["head", "full"] = "head"
    clinic_view_margin_m: float = Field(default=0.15, ge=0.0, le=2.0)
    #: Knock the camera this many seconds after the first head_motion request (the demo's
    #: tracking phase; sim/camera_bump.py), by camera_bump_shift_mm and camera_bump_turn_deg
    #: along oblique axes; < 0: never.
    camera_bump_at_s: float = -1.0
    camera_bump_shift_mm: float = Field(default=2.0, ge=0.0, le=50.0)
    camera_bump_turn_deg: float = Field(default=0.2, ge=0.0, le=10.0)
    #: Non-rigid face motion of a library head: none, talk, yawn, twitch.
    face_motion: str = "none"
    seed: int = 0
    #: Threads open3d may use for ray casting (keep a core for the rest of the stack).
    render_threads: int = Field(default=1, ge=1)
    #: Infrared frames: every depth frame while the board is mounted, else at this rate (Hz).
    ir_rate_hz_without_board: float = Field(default=1.0, ge=0)
    #: A compliant scalp (sim/scalp.py) and a flange F/T sensor (sim/force_sensor.py) on
    #: ``sim/wrench``: the coil may press on the head, a contact is a force, not a stop; a
    #: force above ``scalp_max_force_n`` or a coil reaching the bone is the arm's protective
    #: stop (a UR's force limit). Off: the head is rigid and any contact is a stop, as before.
    scalp: bool = False
    scalp_stiffness_n_mm: float = Field(default=1.0, gt=0, le=100)
    scalp_damping_n_s_m: float = Field(default=20.0, ge=0, le=1000)
    scalp_thickness_mm: float = Field(default=6.0, gt=0, le=20)
    scalp_max_force_n: float = Field(default=20.0, gt=0)
    ft_rate_hz: float = Field(default=125.0, gt=0, le=1000)
    ft_force_noise_n: float = Field(default=0.05, ge=0, le=10)
    ft_max_bias_n: float = Field(default=2.0, ge=0, le=50)

    @field_validator("noise", mode="before")
    @classmethod
    def _noise_name(cls, value):
        """true/false (or their spellings) for the simple model or none; else a profile name."""
        from tmsbot.sim.kinect_noise import PROFILE_NAMES

        if isinstance(value, str):
            key = value.strip().lower()
            if key in ("true", "1", "on", "yes", "simple"):
                return True
            if key in ("false", "0", "off", "no"):
                return False
            if key not in PROFILE_NAMES:
                raise ValueError(f"noise must be true, false or one of {list(PROFILE_NAMES)}")
            return key
        return value

    @field_validator("head")
    @classmethod
    def _head_name(cls, value: str) -> str:
        from tmsbot.sim.head_library import HEAD_NAMES

        if value != "default" and value not in HEAD_NAMES:
            raise ValueError(f"head must be 'default' or one of {list(HEAD_NAMES)}")
        return value

    @field_validator("face_motion")
    @classmethod
    def _face_motion_name(cls, value: str) -> str:
        from tmsbot.sim.head_library import FACE_MOTIONS

        if value not in FACE_MOTIONS:
            raise ValueError(f"face_motion must be one of {list(FACE_MOTIONS)}")
        return value
