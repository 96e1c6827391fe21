"""Simulator wiring: servo set-points in; joint state, depth/IR frames and ground truth out.

Two clocks run in one process: the arm's controller at its control period (joint state every
period) and the camera at its frame rate. A depth frame's ``stamp_ns`` is the instant the scene
was sampled, before ray casting, as a real camera stamps its exposure; ground truth for that
instant goes out on ``sim/truth/state`` with the same stamp.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import time

import numpy as np

from tmsbot.schemas import (
    CameraIntrinsics,
    DepthFrame,
    InfraredFrame,
    JointState,
    OperatorRequest,
    Pose,
    SafetyEvent,
    ServoCommand,
    SimTruth,
    now_ns,
)
from tmsbot.services.service import Service
from tmsbot.sim.camera_bump import CameraBumpSchedule
from tmsbot.sim.config import SimSettings

log = logging.getLogger("tmsbot.sim")

SETTLED_RAD = 2e-4
SETTLED_RAD_S = 2e-3


class Shifted:
    """A motion profile started at world time ``t0_s`` (still before it)."""

    def __init__(self, profile, t0_s: float) -> None:
        self.profile, self.t0_s = profile, t0_s

    def pose(self, t_s: float) -> np.ndarray:
        return self.profile.pose(max(0.0, t_s - self.t0_s))


class SimService(Service):
    name = "sim"
    Settings = SimSettings

    def __init__(self, settings: SimSettings, bus) -> None:
        super().__init__(settings, bus)
        self.counts = {"frames": 0, "servo": 0, "protective_stops": 0, "contacts": 0}
        self._origin = time.monotonic()
        self._contact = False
        self._source_stamp_ns = 0
        #: The phantom rig with ``head_mover=robot`` (sim/phantom.py), else None.
        self.phantom = None
        #: A knock of the camera on a schedule (sim/camera_bump.py; camera_bump_at_s).
        self.bump = CameraBumpSchedule(
            settings.camera_bump_at_s, settings.camera_bump_shift_mm, settings.camera_bump_turn_deg
        )
        #: (render ms, encode + publish ms) of recent frames, for the heartbeat.
        self._timing: collections.deque[tuple[float, float]] = collections.deque(maxlen=90)

    # ----- world -------------------------------------------------------------------------
    def _target(self) -> np.ndarray:
        if self.settings.target_file:
            from tmsbot.sim.mri_example import planned_target_in_head

            return planned_target_in_head(self.settings.target_file, self.settings.mri_truth_file)
        T_head_target = self._head_shape().scalp_target(self.settings.target)
        T_gap = np.eye(4)
        T_gap[2, 3] = -self.settings.target_gap_mm / 1000.0  # target z points into the head
        return T_head_target @ T_gap

    def _head_shape(self):
        """The head the settings name (built once): a mesh file, a library head, or the
        default head (``head_library``'s ``average`` has its geometry)."""
        if getattr(self, "_head", None) is None:
            from tmsbot.sim.head_library import head_shape, load_head_mesh

            s = self.settings
            if s.head_mesh:
                self._head = load_head_mesh(
                    s.head_mesh,
                    units=s.head_mesh_units,
                    recentre=s.head_mesh_recentre,
                    frame=s.head_mesh_frame,
                    hair_coverage=s.head_mesh_hair,
                )
            else:
                self._head = head_shape(
                    "average" if s.head == "default" else s.head, seed=s.head_seed
                )
            log.info("event=head name=%s extent_m=%s", self._head.name, self._head.extent_m)
        return self._head

    def _build_world(self, tool: str, q0=None, T_base_head0=None, T_base_seat=None):
        from tmsbot.sim.kinect import KinectNoise
        from tmsbot.sim.world import SimWorld

        s = self.settings
        if isinstance(s.noise, str):
            noise = s.noise  # a Kinect v2 profile name
        else:
            noise = KinectNoise() if s.noise else KinectNoise.off()
        # The default head without face motion stays head_model's mesh, as before.
        plain = not s.head_mesh and s.head == "default" and s.face_motion == "none" and not s.hair
        return SimWorld(
            model=s.model,
            tool=tool,
            T_base_head0=T_base_head0,
            T_head_target=self._target(),
            render_robot=s.render_robot,
            noise=noise,
            seed=s.seed,
            nthreads=s.render_threads,
            q0=q0,
            head=None if plain else self._head_shape(),
            hair=s.hair,
            face_motion=s.face_motion,
            scene=s.scene,
            scene_seed=s.scene_seed,
            T_base_seat=T_base_seat,
            view_margin_m=s.clinic_view_margin_m if s.clinic_view == "head" else None,
            control_period_s=s.control_period_s,
            delay_cycles=s.delay_cycles,
            max_joint_speed_rad_s=(s.max_joint_speed_rad_s,) * 6,
            max_joint_acc_rad_s2=(s.max_joint_acc_rad_s2,) * 6,
        )

    def _world_time(self) -> float:
        return time.monotonic() - self._origin

    def _set_profile(self, spec: str) -> None:
        """``spec``: a profile name, then optional ``key=value`` numbers for its constructor,
        e.g. ``"sudden_turns turn_s=0.25"`` (turns faster than the compensator allows)."""
        from tmsbot.sim.motion import make_profile

        s = self.settings
        name, *options = spec.split()
        kwargs = {}
        for option in options:
            key, sep, value = option.partition("=")
            try:
                kwargs[key] = float(value)
            except ValueError:
                raise ValueError(f"profile option must be key=number, got {option!r}") from None
            if not sep:
                raise ValueError(f"profile option must be key=number, got {option!r}")
        if name == "random_smooth":
            kwargs["seed"] = s.profile_seed
        if name != "still":
            kwargs = {
                "max_speed_m_s": s.max_head_speed_m_s,
                "max_angular_speed_rad_s": float(np.radians(s.max_head_speed_deg_s)),
            } | kwargs
        profile = make_profile(name, **kwargs)
        world = self.world
        world.step(self._world_time())
        self.bump.motion_started(world.t_s)
        if self.phantom is not None:  # the phantom arm plays it, from where the head is
            self.phantom.play(profile)
            log.info("event=head_motion profile=%s mover=robot", name)
            return
        # Rebase so the head continues from where it is, whatever the profile's pose at 0.
        world.T_base_head0 = world.T_base_head @ np.linalg.inv(profile.pose(0.0))
        world.profile = Shifted(profile, world.t_s)
        log.info("event=head_motion profile=%s", name)

    def _mount(self, tool: str) -> None:
        q = self.world.robot.q()
        T_base_head = self.world.T_base_head.copy()
        T_base_seat = self.world.T_base_seat  # the room stays where it was
        self.world.close()
        self._origin = time.monotonic()
        self.world = self._build_world(
            tool, q0=q, T_base_head0=T_base_head, T_base_seat=T_base_seat
        )
        self._emulate_controller()
        self._attach_phantom()
        log.info("event=tool_mounted tool=%s", tool)

    # ----- service -------------------------------------------------------------------------
    def _emulate_controller(self) -> None:
        """With ``arm_control=ur-emulator``: the world's arm is driven by the emulated UR
        controller (its servers start once; a rebuilt world's arm is handed to it)."""
        if self.settings.arm_control != "ur-emulator":
            return
        from tmsbot.sim.ur_controller import EmulatedArm, URController
        from tmsbot.sim.ur_servers import URServers

        s = self.settings
        if getattr(self, "ur_controller", None) is None:
            self.ur_controller = URController(self.world.robot, s.ur_emulator_series)
            self.ur_servers = URServers(self.ur_controller, s.ur_emulator_host).start()
        else:
            with self.ur_controller.lock:
                self.ur_controller.robot = self.world.robot
        self.world.robot = EmulatedArm(self.ur_controller)

    def _attach_phantom(self) -> None:
        """With ``head_mover=robot``: the world's head rides the phantom arm (sim/phantom.py),
        its controller served over RTDE on ``phantom_host``; a rebuilt world keeps the rig."""
        s = self.settings
        if s.head_mover != "robot":
            return
        from tmsbot.sim.phantom import attach_phantom, serve_phantom

        first = self.phantom is None
        self.phantom = attach_phantom(self.world, self.phantom, s.phantom_model, s.phantom_render)
        if first and s.phantom_host:
            self.phantom_servers = serve_phantom(self.phantom, s.phantom_host)

    async def run(self) -> None:
        s = self.settings
        self.world = await asyncio.to_thread(self._build_world, s.tool)
        self._emulate_controller()
        self._attach_phantom()
        self._origin = time.monotonic()
        if s.profile != "still":
            self._set_profile(s.profile)
        k = self.world.renderer.intrinsics
        self.intrinsics = CameraIntrinsics(
            width=k.width,
            height=k.height,
            fx=k.fx,
            fy=k.fy,
            cx=k.cx,
            cy=k.cy,
            camera_id="sim-kinect-v2",
        )
        self.pub_state = self.bus.publisher("sim/joint_state")
        self.pub_depth = self.bus.publisher("sim/depth")
        self.pub_ir = self.bus.publisher("sim/ir")
        self.pub_truth = self.bus.publisher("sim/truth/state")
        self.pub_safety = self.bus.publisher("sim/safety")
        self.servo = self.bus.subscribe(
            "robot_driver/servo", ServoCommand, latest=False, maxsize=256, wake=False
        )
        self.requests = self.bus.subscribe("operator/request", OperatorRequest)
        log.info("event=sim_ready model=%s tool=%s fps=%.1f", s.model, s.tool, s.fps)
        await asyncio.gather(self._control_loop(), self._camera_loop(), self._request_loop())

    def _safety(self, kind: str, action: str, detail: str) -> None:
        self.pub_safety.put(
            SafetyEvent(
                header=self.pub_safety.header(now_ns(), "base"),
                source="sim",
                kind=kind,
                action=action,
                detail=detail,
            )
        )

    async def _control_loop(self) -> None:
        loop = asyncio.get_running_loop()
        dt = self.settings.control_period_s
        t_next = loop.time()
        while True:
            t_next += dt
            await asyncio.sleep(max(0.0, t_next - loop.time()))
            if loop.time() - t_next > 10 * dt:  # far behind (a tool swap): skip, don't burst
                t_next = loop.time()
            self._advance()
            self._publish_state()
            if self.settings.scalp:
                self._publish_wrench()

    def _advance(self) -> None:
        """Bring the world to now, each servo set-point taking effect at the robot time it
        arrived. This loop runs late now and then (a frame rendered, the CPU taken by the
        stack); the arm it stands for would not. Applying only the newest set-point after a
        late tick, the arm had run its catch-up periods on one set-point, dropped its velocity
        after two and braked: joints braked unevenly and the coil jumped (4.9 mm at a turn's
        end after a 35 ms stall)."""
        now_s, wall_ns = self._world_time(), time.time_ns()
        for servo, recv_ns in self.servo.drain():
            arrived_s = now_s - (wall_ns - recv_ns) * 1e-9
            if arrived_s > self.world.t_s:
                self.world.step(min(arrived_s, now_s))
            self._apply_servo(servo)
        self.world.step(now_s)

    def _apply_servo(self, servo: ServoCommand) -> None:
        robot = self.world.robot
        s = self.settings
        if s.arm_control == "ur-emulator":
            return  # the arm listens to its controller only
        if servo.reset_protective_stop and robot.protective_stop is not None:
            robot.reset_protective_stop()
            self._safety("protective_stop", "resume", "reset by the driver")
        was_stopped = robot.protective_stop is not None
        q = np.asarray(servo.position_rad)
        if s.arm_control == "servoj":
            stop = robot.servoj(q, servo.header.stamp_ns, s.servoj_lookahead_time_s, s.servoj_gain)
        else:
            stop = robot.command(q, servo.header.stamp_ns, np.asarray(servo.velocity_rad_s))
        self.counts["servo"] += 1
        self._source_stamp_ns = servo.header.source_stamp_ns
        if stop is not None and not was_stopped:
            self.counts["protective_stops"] += 1
            log.warning("event=protective_stop reason=%r", stop.reason)
            self._safety("protective_stop", "stop", stop.reason)

    def _publish_state(self) -> None:
        robot = self.world.robot
        q, qd = robot.q(), robot.qd()
        settled = bool(
            np.abs(q - robot.target()).max() < SETTLED_RAD and np.abs(qd).max() < SETTLED_RAD_S
        )
        self.pub_state.put(
            JointState(
                header=self.pub_state.header(now_ns(), "joints", self._source_stamp_ns),
                model=self.settings.model,
                position_rad=tuple(q.tolist()),
                velocity_rad_s=tuple(qd.tolist()),
                protective_stop=robot.protective_stop is not None,
                settled=settled,
            )
        )

    async def _camera_loop(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.settings.fps
        t_next = loop.time()
        last_ir = 0.0
        while True:
            t_next += period
            await asyncio.sleep(max(0.0, t_next - loop.time()))
            if loop.time() - t_next > period:  # behind: drop frames rather than burst
                t_next = loop.time()
            self._advance()
            self._knock_camera()
            stamp_ns = now_ns()
            t0 = time.perf_counter()
            world = self.world
            world.place_objects()
            if self.phantom is not None and self.settings.phantom_render:
                from tmsbot.sim.phantom import place_in_renderer

                place_in_renderer(world.renderer, self.phantom)
            # The calibrator needs IR while the board is on; 10 Hz is plenty and halves the cost.
            ir_period = 0.1 if world.tool == "board" else self._ir_period()
            with_ir = ir_period is not None and loop.time() - last_ir >= ir_period
            # A depth-only frame on the loop, not a worker thread: open3d's ray casting holds
            # the GIL, so a thread only interleaved it with the control loop, and each
            # hand-back of the GIL could wait out Python's 5 ms switch interval (a frame left
            # 0.9 ms later, p50). The control loop's tick waits for it (3-4 ms) at worst, and
            # the set-points that arrived meanwhile still count at their times (_advance).
            # With the board on (calibration) or IR wanted, a frame goes to a thread: the board
            # fills much of the image, so the arm's links are cast over a large rectangle and
            # the IR albedo is supersampled; on the loop that blocked the control loop past the
            # driver's 100 ms joint-state age (19 stops in one calibration).
            # The clinic's full frames (~17 ms of CPU) go to a thread too, so the control
            # loop keeps its period (the noise model's array work releases the GIL).
            if with_ir or world.tool == "board" or world.clinic is not None:
                render = world.renderer.render
                frame = await asyncio.to_thread(render, world.T_base_cam, False, with_ir)
                if world is not self.world:  # the tool was swapped while rendering
                    continue
            else:
                frame = world.renderer.render(world.T_base_cam, False, False)
            t1 = time.perf_counter()
            header = self.pub_depth.header(stamp_ns, "cam", stamp_ns)
            self.pub_depth.put(
                DepthFrame.from_array(header, frame.depth_mm, intrinsics=self.intrinsics)
            )
            self._timing.append((1000.0 * (t1 - t0), 1000.0 * (time.perf_counter() - t1)))
            if with_ir:
                last_ir = loop.time()
                self.pub_ir.put(
                    InfraredFrame.from_array(
                        self.pub_ir.header(stamp_ns, "cam", stamp_ns), frame.ir
                    )
                )
            self._publish_truth(stamp_ns)
            self.counts["frames"] += 1

    def _knock_camera(self) -> None:
        """The scheduled knock of the camera, when it is due: the camera's pose jumps (the
        truth follows it; the calibration does not)."""
        T_cam0_cam = self.bump.due(self.world.t_s)
        if T_cam0_cam is not None:
            self.world.T_base_cam = self.world.T_base_cam @ T_cam0_cam
            s = self.settings
            log.warning(
                "event=camera_bump shift_mm=%.2f turn_deg=%.3f",
                s.camera_bump_shift_mm,
                s.camera_bump_turn_deg,
            )

    def _ir_period(self) -> float | None:
        rate = self.settings.ir_rate_hz_without_board
        return None if rate <= 0 else 1.0 / rate

    def _publish_truth(self, stamp_ns: int) -> None:
        truth = self.world.truth()
        coil = self.world.tool == "coil"
        # With a compliant scalp a contact is a force (_publish_wrench), not an event.
        if coil and not self.settings.scalp and truth["contact"] != self._contact:
            self._contact = truth["contact"]
            if self._contact:
                self.counts["contacts"] += 1
            self._safety(
                "contact",
                "stop" if self._contact else "resume",
                f"coil-head clearance {truth['clearance_mm']:.1f} mm",
            )
        pose = Pose.from_matrix
        self.pub_truth.put(
            SimTruth(
                header=self.pub_truth.header(stamp_ns, "base", stamp_ns),
                T_base_head=pose(truth["T_base_head"]),
                T_base_cam=pose(truth["T_base_cam"]),
                T_base_flange=pose(truth["T_base_flange"]),
                T_base_coil=pose(truth["T_base_coil"]),
                T_cam_head=pose(truth["T_cam_head"]),
                T_base_target=pose(truth["T_base_target"]),
                coil_error_mm=truth["coil_error_mm"] if coil else None,
                coil_error_deg=truth["coil_error_deg"] if coil else None,
                coil_clearance_mm=truth["clearance_mm"] if coil else None,
            )
        )

    # ----- force (compliant scalp, F/T sensor) ----------------------------------------------
    def _force_sensor(self):
        if getattr(self, "_ft", None) is None:
            from tmsbot.sim.force_sensor import ForceTorqueSensor, SensorSpec

            s = self.settings
            spec = SensorSpec(
                rate_hz=s.ft_rate_hz,
                force_noise_n=s.ft_force_noise_n,
                max_force_bias_n=s.ft_max_bias_n,
            )
            self._ft = ForceTorqueSensor(spec, seed=s.seed)
            self.pub_wrench = self.bus.publisher("sim/wrench")
            self.pub_truth_wrench = self.bus.publisher("sim/truth/wrench")
            self._force_stop = False
        return self._ft

    def _publish_wrench(self) -> None:
        """The sensor's reading on ``sim/wrench`` when one is due, the true contact wrench on
        ``sim/truth/wrench``; a force above ``scalp_max_force_n`` or a coil on the bone is
        the arm's protective stop (one ``force`` stop event per excursion)."""
        from tmsbot.schemas import Wrench
        from tmsbot.schemas.force import wrench_in_frame

        sensor, world, s = self._force_sensor(), self.world, self.settings
        if world.scalp is None:
            from tmsbot.sim.scalp import ScalpModel

            world.enable_scalp(
                ScalpModel(
                    stiffness_n_m=s.scalp_stiffness_n_mm * 1e3,
                    damping_n_s_m=s.scalp_damping_n_s_m,
                    thickness_m=s.scalp_thickness_mm * 1e-3,
                )
            )
        contact = world.contact_wrench()
        if contact is None:
            return
        reading = sensor.sample(contact.wrench_flange, world.t_s)
        if reading is None:
            return
        stamp = now_ns()
        T_flange_coil = world.T_flange_coil

        def message(pub, w, zeroed):
            tool = wrench_in_frame(w, T_flange_coil)
            return Wrench(
                header=pub.header(stamp, "flange"),
                force_n=tuple(w[:3].tolist()),
                torque_n_m=tuple(w[3:].tolist()),
                force_tool_n=tuple(tool[:3].tolist()),
                torque_tool_n_m=tuple(tool[3:].tolist()),
                zeroed=zeroed,
            )

        self.pub_wrench.put(message(self.pub_wrench, reading, False))
        if getattr(self, "ur_controller", None) is not None:
            # The emulated UR reports the same reading as its TCP force (tool0, base axes).
            R = world.robot.T_base_tool0()[:3, :3]
            self.ur_controller.tcp_force = [
                *(R @ reading[:3]).tolist(),
                *(R @ reading[3:]).tolist(),
            ]
        self.pub_truth_wrench.put(message(self.pub_truth_wrench, contact.wrench_flange, True))
        force_n, depth_m = contact.normal_force_n, contact.depth_m
        over = force_n > s.scalp_max_force_n or depth_m > s.scalp_thickness_mm * 1e-3
        if over != self._force_stop:
            self._force_stop = over
            if over:
                self.counts["protective_stops"] += 1
                log.warning("event=force_stop force_n=%.1f", force_n)
            self._safety(
                "force",
                "stop" if over else "resume",
                f"contact force {force_n:.1f} N, depth {depth_m * 1e3:.1f} mm",
            )

    async def _request_loop(self) -> None:
        async for request in self.requests:
            try:
                if request.action == "mount_tool":
                    if request.detail not in ("coil", "board", "none"):
                        raise ValueError(
                            f"mount_tool takes coil, board or none, got {request.detail!r}"
                        )
                    self._mount(request.detail)
                elif request.action == "head_motion":
                    self._set_profile(request.detail or "still")
                elif request.action == "sensor_fault" and self.settings.scalp:
                    self._force_sensor().fault(request.detail)
                    log.warning("event=sensor_fault detail=%r", request.detail)
            except ValueError as error:
                self.last_error = str(error)
                log.warning("event=request_refused action=%s error=%r", request.action, str(error))

    def _timing_detail(self) -> dict[str, str]:
        if not self._timing:
            return {}
        render, publish = np.percentile(np.asarray(self._timing), [50, 95], axis=0).T
        return {
            "render_ms_p50_p95": f"{render[0]:.1f}/{render[1]:.1f}",
            "publish_ms_p50_p95": f"{publish[0]:.1f}/{publish[1]:.1f}",
        }

    def detail(self) -> dict[str, str]:
        return {
            **{k: str(v) for k, v in self.counts.items()},
            **self._timing_detail(),
            "tool": getattr(getattr(self, "world", None), "tool", "-"),
        }
