"""``tmsbot demo``: the stack as processes, the operator's stages, then the report and a summary.

The stack comes from ``deploy/stack.toml`` with the demo's own router port (so a demo never
meets another stack on this machine), the recording, calibration file and logs in ``--out``.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from tmsbot.services.demo.operator import DemoOperator, StageError
from tmsbot.services.ports import free_port
from tmsbot.services.recorder.targets import (  # TARGETS: the benches read them here
    TARGETS,  # noqa: F401
    TargetCheck,
    check_targets,
    summary_rows,
)

SERVICES = [
    "sim",
    "camera",
    "head-tracker",
    "calibrator",
    "ik-solver",
    "motion-compensator",
    "robot-driver",
    "recorder",
]

#: Exit codes: a stage failed (1), no recording (2), the run completed but missed a target or
#: had a contact or a protective stop (3; ``--keep-going`` reports it and exits 0), the record
#: is contested (4: a key had more than one publisher; the report gives no figures, and
#: ``--keep-going`` does not change that).
EXIT_STAGE_FAILED, EXIT_NO_RECORDING, EXIT_TARGETS_MISSED, EXIT_CONTESTED = 1, 2, 3, 4


@dataclass
class DemoOptions:
    duration_s: float = 60.0
    profile: str = "random_smooth"
    out: Path = Path("out/demo")
    stack_file: Path | None = None
    #: Reuse this calibration instead of calibrating (the file of a previous run).
    calibration_file: Path | None = None
    calibration_timeout_s: float = 240.0
    prediction: bool = True
    rig: str = "demo"
    seed: int = 0
    #: Secured bus (services/security): every process a client with its own user, passwords
    #: from the user's state folder (made at the first start). False: the open bus.
    secured: bool = True
    #: The arm: "sim" (follows set-point and velocity), "servoj" (the simulated arm as
    #: UR's servoJ: positions only), "ur-emulator" (robot-driver's ur-rtde backend, the real
    #: ur_rtde library, to the emulated controller in the simulator).
    robot: str = "sim"
    extra_sets: dict[str, list[str]] = field(default_factory=dict)
    #: Report missed targets, contact and protective stops but exit 0 (an exploration run).
    keep_going: bool = False
    #: Contact mode at this force (N): a compliant scalp and an F/T sensor in the simulator,
    #: the compensator holds the coil on the scalp (None: hover at the taught gap).
    contact_force_n: float | None = None
    #: A stimulation session while tracking: a protocol the stimulator knows (single, rtms,
    #: itbs) or a protocol file; tracking lasts until the session ends (at least duration_s).
    protocol: str | None = None
    #: More processes for the stack (``ProcessSpec`` fields), e.g. the phantom's joint logger
    #: of the acceptance test (sim/phantom_acceptance.py); ``extra_sets`` reach them by name.
    extra_processes: list[dict] = field(default_factory=list)
    #: On a planned target (services/demo/navigation.py): the MRI head model ("example": the
    #: shipped plan of the simulator's head) and the target file; the navigator registers,
    #: the compensator follows the plan, nothing is taught.
    mri: Path | str | None = None
    target: Path | None = None


def robot_sets(robot: str, sets: dict[str, list[str]]) -> dict[str, list[str]]:
    """Settings of sim and robot-driver for ``robot`` (see ``DemoOptions.robot``). With servoJ
    (servoj, ur-emulator) the lookahead filter smooths the commands, as on a UR, instead of
    the driver's smoother: 50 ms lookahead for its 50 ms, so the compensator's delay holds."""
    if robot == "sim":
        return {}
    if robot == "servoj":
        return {
            "sim": [*sets.get("sim", []), "arm_control=servoj", "servoj_lookahead_time_s=0.05"],
            "robot-driver": [*sets.get("robot-driver", []), "command_smoothing_ms=0"],
        }
    if robot == "ur-emulator":
        from tmsbot.services.ports import free_loopback_host

        host = free_loopback_host()
        return {
            "sim": [*sets.get("sim", []), "arm_control=ur-emulator", f"ur_emulator_host={host}"],
            "robot-driver": [
                *sets.get("robot-driver", []),
                "backend=ur-rtde",
                f"rtde_host={host}",
                "rtde_lookahead_time_s=0.05",
                "command_smoothing_ms=0",
            ],
        }
    raise ValueError(f"robot must be sim, servoj or ur-emulator, got {robot!r}")


def demo_stack(options: DemoOptions, port: int):
    """The launch spec for this demo: the stack file, re-pointed at this run's port and files."""
    from tmsbot.services.supervisor.config import default_stack_file
    from tmsbot.services.supervisor.stack import load_stack

    stack = load_stack(options.stack_file or default_stack_file())
    out = options.out.resolve()
    endpoint = f"tcp/127.0.0.1:{port}"
    stack.stack.rig = options.rig
    stack.stack.env |= {
        "TMSBOT_BUS_RIG": options.rig,
        "TMSBOT_BUS_CONNECT": json.dumps([endpoint]),
        "TMSBOT_BUS_MULTICAST_SCOUTING": "false",
    }
    sets = {
        "recorder": [f"path={out / 'run.mcap'}"],
        "calibrator": [f"calibration_file={out / 'calibration.json'}"],
        "motion-compensator": [f"predict={'true' if options.prediction else 'false'}"],
        "sim": [f"profile_seed={options.seed}"],
    }
    sets |= robot_sets(options.robot, sets)
    if options.contact_force_n is not None:
        sets["sim"].append("scalp=true")
        sets["motion-compensator"] += [
            "target_mode=contact",
            f"contact_force_n={options.contact_force_n:g}",
        ]
    if options.protocol is not None:
        sets.setdefault("stimulator", []).append(f"protocol={options.protocol}")
    if options.mri is not None:
        from tmsbot.services.demo import navigation

        plan = navigation.plan_files(options.mri, options.target, options.extra_sets, options.out)
        for name, extra in navigation.navigation_sets(plan).items():
            sets.setdefault(name, []).extend(extra)
        if not any(spec.name == "navigator" for spec in stack.process):
            stack.process.append(navigation.navigator_process(["router", "head-tracker"]))
    for name, extra in options.extra_sets.items():
        sets.setdefault(name, []).extend(extra)
    if options.extra_processes:
        from tmsbot.services.supervisor.stack import ProcessSpec

        stack.process.extend(ProcessSpec(**fields) for fields in options.extra_processes)
    for spec in stack.process:
        if spec.name == "router":
            spec.command = ["tmsbot", "router", "-l", endpoint]
            spec.ready_tcp = f"127.0.0.1:{port}"
        services = spec.services() or [spec.name]
        for service in services:
            # a composed process (tmsbot run a b c) takes --set SERVICE.name=value
            prefix = f"{service}." if len(services) > 1 else ""
            for item in sets.get(service, []):
                spec.command += ["--set", prefix + item]
    return stack


def print_summary(report: dict, stream=None) -> list[TargetCheck]:
    """The short table a user reads first (to ``stream``, default the current ``sys.stdout``,
    so a caller's redirection holds), then what was missed; returns the missed checks (every
    target of ``check_targets``: coil, head tracking, latency, no contact, no protective
    stop; a figure the recording cannot give counts as missed, it is never compared)."""
    stream = sys.stdout if stream is None else stream
    rows = summary_rows(report)
    width = max(len(r[0]) for r in rows)
    print("\n" + "-" * 96, file=stream)
    for name, value, target in rows:
        print(f"{name:<{width}}  {value:<40} {target}", file=stream)
    print("-" * 96, file=stream)
    missed = [check for check in check_targets(report) if not check.met]
    if missed:
        print("targets NOT met: " + "; ".join(c.describe() for c in missed), file=stream)
    else:
        print(
            "targets met (coil, head tracking, latency; no contact, no protective stop)",
            file=stream,
        )
    return missed


async def run_stages(options: DemoOptions, port: int, progress, bus: dict | None = None) -> None:
    from tmsbot.services.bus import Bus, BusSettings

    settings = BusSettings(
        **{"rig": options.rig, "connect": [f"tcp/127.0.0.1:{port}"], "listen": ["tcp/127.0.0.1:0"]}
        | (bus or {})
    )
    async with Bus(settings, "demo") as bus:
        operator = DemoOperator(
            bus, progress, calibrator_log=options.out / "logs" / "calibrator.log"
        )
        services = SERVICES + (["stimulator"] if options.protocol is not None else [])
        services += ["navigator"] if options.mri is not None else []
        await operator.wait_for_services(services, timeout_s=90)
        if options.calibration_file is None:
            await operator.calibrate(options.calibration_timeout_s)
        else:
            progress(f"calibration reused from {options.calibration_file}")
        await operator.mount_coil()
        await operator.wait_for_tracking(timeout_s=30)
        await asyncio.sleep(1.0)  # a few frames of a settled reference before teaching
        if options.mri is None:
            await operator.teach_target()
        else:  # the target is the plan's once the navigator has registered the MRI
            from tmsbot.services.demo.navigation import wait_for_registration

            await wait_for_registration(bus, progress)
        await operator.approach(timeout_s=60)
        if options.protocol is None:
            await operator.track(options.duration_s, options.profile)
        else:
            await operator.stimulate(options.duration_s, options.profile)
        await asyncio.sleep(0.5)


def _interrupt(signum, frame) -> None:
    """SIGTERM handler: raise KeyboardInterrupt in the main thread (the demo's stop path)."""
    raise KeyboardInterrupt(f"signal {signum}")


def run_demo(options: DemoOptions) -> int:
    """Run the demo; returns the exit code (non-zero: a stage failed, said why)."""
    from tmsbot.services.recorder.cli import report_file
    from tmsbot.services.recorder.navigation_report import NavigationCollector
    from tmsbot.services.recorder.report import report_json
    from tmsbot.services.supervisor.supervise import Supervisor

    out = options.out
    if out.exists():
        shutil.rmtree(out)
    (out / "logs").mkdir(parents=True)
    if options.calibration_file is not None:
        shutil.copy(options.calibration_file, out / "calibration.json")
    started = time.monotonic()

    def progress(text: str) -> None:
        print(f"[demo {time.monotonic() - started:6.1f} s] {text}", flush=True)

    port = free_port()
    stack = demo_stack(options, port)
    operator_bus = None
    if options.secured:
        from tmsbot.services.security.lab import secure_demo_stack, state_dir

        try:
            operator_bus = secure_demo_stack(stack, out, port)
        except ValueError as error:
            print(f"demo failed: {error} (secured bus; --open runs without)", file=sys.stderr)
            return EXIT_STAGE_FAILED
        progress(
            f"secured bus: a user per process, configs in {out / 'zenoh'}, passwords in "
            f"{state_dir() / 'secrets'} (--open: no passwords)"
        )
    supervisor_log = (out / "logs" / "supervisor.log").open("w")
    supervisor = Supervisor(stack, log_dir=out / "logs", out=supervisor_log, tty=False)
    codes: list[int] = []
    thread = threading.Thread(target=lambda: codes.append(supervisor.run()), daemon=True)
    router_at = json.loads(stack.stack.env["TMSBOT_BUS_CONNECT"])[0]
    progress(f"starting {len(stack.process)} processes, router {router_at}")
    progress(f"logs in {out / 'logs'}")
    thread.start()
    failure = None
    # SIGTERM (a job runner's timeout, `kill`) stops the stack as Ctrl-C does. Without this
    # the demo died at once and its processes, each in its own process group, kept running:
    # a simulator left behind at real-time priority took 1.5 cores until killed by hand.
    main = threading.current_thread() is threading.main_thread()  # signal.signal's rule
    previous_term = signal.signal(signal.SIGTERM, _interrupt) if main else None
    try:
        asyncio.run(run_stages(options, port, progress, operator_bus))
    except StageError as error:
        failure = str(error)
    except KeyboardInterrupt:
        failure = "interrupted"
    finally:
        if main:  # a second SIGTERM must not cut the stop short
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        progress("stopping the stack")
        supervisor.request_stop()
        thread.join(timeout=30)
        supervisor_log.close()
        if main:
            signal.signal(signal.SIGTERM, previous_term)
    peak_rss_mb = supervisor.peak_total_rss / 1e6
    peak_pss_mb = supervisor.peak_total_pss / 1e6
    (out / "memory.json").write_text(
        json.dumps(
            {
                "what": "PSS per process (bytes), sampled every pss_period_s by the supervisor",
                "samples": [
                    {"t_s": round(t, 2), "pss_bytes": per} for t, per in supervisor.pss_samples
                ],  # fmt: skip
            }
        )
        + "\n"
    )
    recording = out / "run.mcap"
    if not recording.exists():
        print(
            f"demo failed: no recording ({failure or 'the recorder did not start'})",
            file=sys.stderr,
        )
        return EXIT_NO_RECORDING
    navigation_messages = NavigationCollector()  # with --mri, from the report's one pass
    report = report_file(
        recording,
        out / "plots",
        out / "report.html",
        on_admitted=navigation_messages.passing if options.mri is not None else None,
    )
    report["demo"] = {
        "duration_s": options.duration_s,
        "profile": options.profile,
        "prediction": options.prediction,
        "robot": options.robot,
        "secured": options.secured,
        "contact_force_n": options.contact_force_n,
        "protocol": options.protocol,
        "peak_stack_rss_mb": round(peak_rss_mb, 1),
        "peak_stack_pss_mb": round(peak_pss_mb, 1),
        "failure": failure,
    }
    (out / "report.json").write_text(report_json(report) + "\n")
    progress(
        f"report: {out / 'report.html'} ({out / 'report.json'}, plots in {out / 'plots'}), "
        f"recording: {recording} (opens in Foxglove as a 3D scene)"
    )
    missed = print_summary(report)
    if options.mri is not None:
        from tmsbot.services.demo import navigation

        missed += navigation.report_navigation(report, options, navigation_messages.taken)
        (out / "report.json").write_text(report_json(report) + "\n")
    print(
        f"whole stack peak memory: {peak_pss_mb:.0f} MB PSS, shared pages counted once "
        f"(target <= {TARGETS['stack_pss_mb']:.0f} MB; the RSS of every process summed, "
        f"shared libraries in each: {peak_rss_mb:.0f} MB)"
    )
    if failure is not None:
        print(f"demo failed: {failure}", file=sys.stderr)
        return EXIT_STAGE_FAILED
    if report.get("verdict"):
        print(f"demo failed: {report['verdict']}", file=sys.stderr)
        return EXIT_CONTESTED
    if missed and not options.keep_going:
        print(
            f"demo missed {len(missed)} target(s): "
            + "; ".join(c.describe() for c in missed)
            + " (--keep-going to report only)",
            file=sys.stderr,
        )
        return EXIT_TARGETS_MISSED
    return 0
