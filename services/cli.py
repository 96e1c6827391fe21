"""The ``tmsbot`` command line: run services, look at the bus, and the tools built on them.

Heavy libraries are imported inside the command that needs them, so ``tmsbot --help`` is quick.
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
import time
from pathlib import Path
from typing import Annotated

#: One BLAS thread a process, set before numpy loads OpenBLAS (a user's value wins). Every
#: tmsbot process is one service on a machine it shares with the others; OpenBLAS's own
#: threads (one a core) busy-wait after each product, so the simulator's correlated-noise
#: field (two 300 x 32 x 300 products a frame while the calibration board fills the image)
#: kept 1.25 cores busy instead of 0.6, at real-time priority: the robot driver then ran at
#: half its rate and the demo's calibration with the Kinect v2 `nominal` profile took 5-6 s
#: a pose instead of 2 and timed out (tests/services/test_cli_blas_threads.py).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import typer  # noqa: E402

from tmsbot.services.cli_options import ConfigOpt, ListenOpt, RigOpt, bus_options, bus_settings

app = typer.Typer(
    help="tmsbot: keep a TMS coil on target while the head moves.",
    no_args_is_help=True,
    add_completion=False,
)


def parse_sets(pairs: list[str] | None) -> dict[str, object]:
    """``["name=value", ...]`` -> dict; values parsed as JSON when they are JSON."""
    result: dict[str, object] = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise typer.BadParameter(f"--set takes name=value, got {pair!r}")
        name, value = pair.split("=", 1)
        try:
            result[name.strip()] = json.loads(value)
        except json.JSONDecodeError:
            result[name.strip()] = value
    return result


def resolve_key(name_or_key: str, rig: str | None) -> str:
    """A registry name (``head_tracker/pose``) or a full key expression -> key expression."""
    from tmsbot.schemas.keys import DEFAULT_RIG, REGISTRY, key

    if name_or_key.startswith("tmsbot/"):
        return name_or_key
    if name_or_key in REGISTRY:
        return key(name_or_key, rig or DEFAULT_RIG)
    raise typer.BadParameter(f"{name_or_key!r} is neither a key expression nor a registered key")


@app.command()
@bus_options()
def run(
    services: Annotated[
        list[str],
        typer.Argument(
            help="Service to run, e.g. ik-solver; several run composed in this one process "
            "(messages between them handed over as objects, no serialisation)."
        ),
    ],
    set_: Annotated[
        list[str] | None, typer.Option("--set", "-s", help="Setting override name=value.")
    ] = None,
    bus_config=None,
    log_level: Annotated[str, typer.Option(help="DEBUG, INFO, WARNING.")] = "INFO",
) -> None:
    """Run one service as this process until SIGINT/SIGTERM; or several, composed.

    Composed (``tmsbot run head-tracker motion-compensator ik-solver``), each service keeps
    its own settings, heartbeat and health; ``--set`` then names the service:
    ``--set motion-compensator.predict=false``.
    """
    from tmsbot.services.service import load_service

    try:
        classes = [load_service(name) for name in services]
    except ValueError as error:
        raise typer.BadParameter(str(error)) from error
    if len(classes) == 1:
        serve_as_process(classes[0], parse_sets(set_), bus_config, log_level)
        return
    serve_composed_as_process(classes, composed_sets(services, set_), bus_config, log_level)


def composed_sets(services: list[str], pairs: list[str] | None) -> dict[str, dict[str, object]]:
    """``["head-tracker.max_frame_age_ms=80", ...]`` -> {service: {name: value}}."""
    out: dict[str, dict[str, object]] = {name: {} for name in services}
    for pair in pairs or []:
        target, _, rest = pair.partition(".")
        if target not in out or "=" not in rest:
            raise typer.BadParameter(
                f"with several services --set takes SERVICE.name=value (one of "
                f"{', '.join(services)}), got {pair!r}"
            )
        out[target] |= parse_sets([rest])
    return out


def serve_composed_as_process(
    classes: list, overrides: dict[str, dict[str, object]], bus, log_level: str
) -> None:
    """Run several service classes in this process (one event loop, one zenoh session)."""
    from tmsbot.services.service import configure_logging, make_settings, serve_composed

    configure_logging(log_level)
    entries = [(cls, make_settings(cls, overrides[cls.name])) for cls in classes]
    try:
        code = asyncio.run(serve_composed(entries, bus))
    except ValueError as error:
        raise typer.BadParameter(str(error)) from error
    raise typer.Exit(code)


def serve_as_process(cls, overrides: dict[str, object], bus, log_level: str) -> None:
    """Run service class ``cls`` with these setting overrides and exit with its code."""
    from tmsbot.services.service import configure_logging, make_settings, serve

    configure_logging(log_level)
    settings = make_settings(cls, overrides)
    raise typer.Exit(asyncio.run(serve(cls, settings, bus)))


@app.command("config")
def show_config(
    service: str,
    set_: Annotated[list[str] | None, typer.Option("--set", "-s")] = None,
) -> None:
    """Print a service's effective settings (defaults, env, overrides) as JSON."""
    from tmsbot.services.service import load_service, make_settings

    cls = load_service(service)
    settings = make_settings(cls, parse_sets(set_))
    bus = bus_settings()
    typer.echo(
        json.dumps(
            {
                "service": json.loads(settings.model_dump_json()),
                "bus": json.loads(bus.model_dump_json()),
            },
            indent=2,
        )
    )


@app.command()
def keys(rig: RigOpt = None) -> None:
    """Print the key registry: key, model, kind, description (one JSON line each)."""
    from tmsbot.schemas.keys import DEFAULT_RIG, REGISTRY, key

    for name, spec in REGISTRY.items():
        typer.echo(
            json.dumps(
                {
                    "key": key(name, rig or DEFAULT_RIG),
                    "model": spec.model.schema_name,
                    "kind": spec.kind,
                    "description": spec.description,
                }
            )
        )


@app.command()
def router(
    listen: ListenOpt = None,
    config: ConfigOpt = None,
    estop_relay: Annotated[
        bool | None,
        typer.Option(help="Relay e-stop engages (default: when access control is on)."),
    ] = None,
) -> None:
    """Run a zenoh router (the meeting point of every process) until SIGINT/SIGTERM."""
    import signal

    import zenoh

    from tmsbot.services.security.estop import EstopRelay, relay_wanted

    conf = zenoh.Config.from_file(str(config)) if config else zenoh.Config()
    conf.insert_json5("mode", '"router"')
    from tmsbot.services.bus_config import limit_message_size

    limit_message_size(conf)  # an oversized payload is dropped here, not forwarded to all
    if listen or not config:
        conf.insert_json5("listen/endpoints", json.dumps(listen or ["tcp/127.0.0.1:7447"]))
    if not config:
        conf.insert_json5("scouting/multicast/enabled", "false")
    from tmsbot.services.security.lab import refuse_example_passwords

    refused = refuse_example_passwords(conf.get_json("transport/auth/usrpwd"))
    if refused:  # the committed example dictionary must never guard a real router
        typer.echo(f"event=router_refused reason={refused!r}", err=True)
        raise typer.Exit(2)
    stop = {"flag": False}

    def on_signal(*_: object) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    with zenoh.open(conf) as session:
        typer.echo(f"event=router_up zid={session.zid()}", err=True)
        relay = None
        if relay_wanted(conf, estop_relay):
            relay = EstopRelay(session, log=lambda line: typer.echo(line, err=True))
        while not stop["flag"]:
            relay.pump(0.1) if relay else time.sleep(0.1)


def _watch(key_expr: str, settings, on_sample, seconds: float | None, count: int | None) -> None:
    """Subscribe with plain zenoh and call ``on_sample(key, payload, recv_ns)`` until done."""
    import queue

    import zenoh

    from tmsbot.services.bus_config import zenoh_config

    samples: queue.Queue = queue.Queue()
    deadline = None if seconds is None else time.monotonic() + seconds
    seen = 0
    with zenoh.open(zenoh_config(settings)) as session:
        session.declare_subscriber(
            key_expr,
            lambda s: samples.put((str(s.key_expr), s.payload.to_bytes(), time.time_ns())),
        )
        try:
            while (deadline is None or time.monotonic() < deadline) and (
                count is None or seen < count
            ):
                try:
                    item = samples.get(timeout=0.1)
                except queue.Empty:
                    continue
                on_sample(*item)
                seen += 1
        except KeyboardInterrupt:
            pass


@app.command("list")
@bus_options(mode=False, listen=False)
def list_keys(
    seconds: Annotated[float, typer.Option(help="How long to listen.")] = 2.0,
    bus_config=None,
) -> None:
    """List the keys seen on the bus (``tmsbot/**``) with count and rate."""
    from tmsbot.schemas.keys import spec_for_key

    settings = bus_config
    seen: dict[str, int] = {}
    _watch(
        "tmsbot/**",
        settings,
        lambda k, p, t: seen.__setitem__(k, seen.get(k, 0) + 1),
        seconds,
        None,
    )
    for k in sorted(seen):
        spec = spec_for_key(k)
        typer.echo(
            json.dumps(
                {
                    "key": k,
                    "count": seen[k],
                    "rate_hz": round(seen[k] / seconds, 2),
                    "model": spec.model.schema_name if spec else None,
                }
            )
        )


@app.command()
@bus_options(mode=False, listen=False)
def echo(
    key_name: Annotated[str, typer.Argument(metavar="KEY", help="Registered name or key expr.")],
    count: Annotated[int | None, typer.Option("--count", "-n")] = None,
    seconds: Annotated[float | None, typer.Option()] = None,
    bulk: Annotated[bool, typer.Option(help="Print bulk data fields (base64) too.")] = False,
    bus_config=None,
) -> None:
    """Print decoded messages on KEY, one JSON line each (bulk ``data`` elided unless --bulk)."""
    from tmsbot.schemas.keys import spec_for_key

    settings = bus_config

    def on_sample(k: str, payload: bytes, recv_ns: int) -> None:
        spec = spec_for_key(k)
        try:
            obj = json.loads(payload)
            if spec is not None:
                spec.model.from_json(payload)
            valid = spec is not None
        except Exception as error:  # noqa: BLE001 - shown, not raised
            obj, valid = {"error": str(error).splitlines()[0]}, False
        if isinstance(obj, dict) and not bulk and "data" in obj:
            obj["data"] = f"<{len(obj['data'])} base64 chars>"
        typer.echo(json.dumps({"key": k, "recv_ns": recv_ns, "valid": valid, "message": obj}))
        sys.stdout.flush()

    _watch(resolve_key(key_name, settings.rig), settings, on_sample, seconds, count)


@app.command()
@bus_options(mode=False, listen=False)
def hz(
    key_name: Annotated[str, typer.Argument(metavar="KEY")],
    seconds: Annotated[float, typer.Option(help="Measuring window.")] = 5.0,
    bus_config=None,
) -> None:
    """Measure the rate and jitter of KEY over a window; prints one JSON object."""
    import numpy as np

    settings = bus_config
    stamps: list[int] = []
    key_expr = resolve_key(key_name, settings.rig)
    _watch(key_expr, settings, lambda k, p, t: stamps.append(t), seconds, None)
    result: dict[str, object] = {"key": key_expr, "count": len(stamps)}
    if len(stamps) >= 2:
        dt = np.diff(np.asarray(stamps, dtype=np.int64)) / 1e6
        result |= {
            "rate_hz": round(1000.0 / float(dt.mean()), 3),
            "period_ms_mean": round(float(dt.mean()), 3),
            "jitter_ms_std": round(float(dt.std()), 3),
            "period_ms_min": round(float(dt.min()), 3),
            "period_ms_max": round(float(dt.max()), 3),
        }
    typer.echo(json.dumps(result))


@app.command()
def demo(
    duration: Annotated[float, typer.Option(help="Seconds of head motion to track.")] = 60.0,
    profile: Annotated[str, typer.Option(help="Head motion profile.")] = "random_smooth",
    out: Annotated[Path, typer.Option(help="Folder for recording, report, plots, logs.")] = Path(
        "out/demo"
    ),
    calibration: Annotated[
        Path | None,
        typer.Option(
            help="Reuse this calibration file instead of calibrating.", exists=True, dir_okay=False
        ),
    ] = None,
    prediction: Annotated[bool, typer.Option(help="Predict the head forward by the delay.")] = True,
    seed: Annotated[int, typer.Option(help="Seed of the random head motion.")] = 0,
    keep_going: Annotated[
        bool,
        typer.Option(
            "--keep-going", help="Exit 0 when a target is missed or a stop happened (report only)."
        ),
    ] = False,
    robot: Annotated[
        str, typer.Option(help="Arm: sim, servoj (sim arm as UR's servoJ) or ur-emulator.")
    ] = "sim",
    secured: Annotated[
        bool,
        typer.Option(
            "--secured/--open",
            help="Secured bus (the default): a user per process, passwords made at the first "
            "start and kept in the user's state folder, access control, e-stop relay. --open: "
            "no passwords, anyone on the router may put any key.",
        ),
    ] = True,
    contact_force: Annotated[
        float | None,
        typer.Option(help="Contact mode: hold the coil on the scalp at this force (N)."),
    ] = None,
    protocol: Annotated[
        str | None,
        typer.Option(
            help="A stimulation session while tracking (the simulated stimulator): single, "
            "rtms, itbs or a protocol file; the run lasts until it is done."
        ),
    ] = None,
    mri: Annotated[
        str | None,
        typer.Option(
            help="On a planned target: the MRI head model (NIfTI, .msh, STL, ...), or 'example' "
            "(the shipped plan of the simulator's head); the navigator registers it, no teach.",
        ),
    ] = None,
    target: Annotated[
        Path | None,
        typer.Option(help="The planned target file for --mri FILE (any format tmsbot plan reads)."),
    ] = None,
    stack: Annotated[
        Path | None,
        typer.Option(
            help="Launch spec instead of deploy/stack.toml (e.g. stack_composed.toml).",
            exists=True,
            dir_okay=False,
        ),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            "-s",
            help="A service's setting, SERVICE.name=value (e.g. sim.noise=nominal sim.head=...).",
        ),
    ] = None,
) -> None:
    """The whole mission in simulation: calibrate, teach, approach, track, then report."""
    from tmsbot.services.demo.run import DemoOptions, run_demo

    extra_sets: dict[str, list[str]] = {}
    for pair in set_ or []:
        service, _, item = pair.partition(".")
        if not service or "=" not in item:
            raise typer.BadParameter(f"--set takes SERVICE.name=value, got {pair!r}")
        extra_sets.setdefault(service, []).append(item)

    options = DemoOptions(
        duration_s=duration,
        profile=profile,
        out=out,
        calibration_file=calibration,
        prediction=prediction,
        seed=seed,
        keep_going=keep_going,
        robot=robot,
        secured=secured,
        contact_force_n=contact_force,
        protocol=protocol,
        mri=mri,
        target=target,
        stack_file=stack,
        extra_sets=extra_sets,
    )
    raise typer.Exit(run_demo(options))


def _mount_subcommands() -> None:
    """Commands owned by services: kinematics, calibration, recorder, supervisor."""
    from tmsbot.services.calibrator.cli import calibrate_app
    from tmsbot.services.ik_solver.cli import kin_app
    from tmsbot.services.recorder.cli import register as register_recorder
    from tmsbot.services.security.cli import register as register_security
    from tmsbot.services.supervisor.cli import register as register_supervisor

    app.add_typer(kin_app, name="kin", help="UR forward and inverse kinematics by hand.")
    app.add_typer(calibrate_app, name="calibrate", help="Intrinsics and hand-eye calibration.")
    register_recorder(app)
    from tmsbot.services.view.cli import register as register_view

    register_view(app)
    register_supervisor(app)
    register_security(app)
    from tmsbot.services.stimulator.cli import register as register_stimulator

    register_stimulator(app)
    from tmsbot.services.navigator.cli import register as register_navigator

    register_navigator(app)
    from tmsbot.services.evaluation.cli import register as register_evaluation

    register_evaluation(app, calibrate_app)


_mount_subcommands()


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":
    main()
