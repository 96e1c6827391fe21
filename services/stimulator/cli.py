"""``tmsbot stimulator``: run the service, check a protocol against a device, export a
recording's pulses for the navigators."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tmsbot.services.cli_options import bus_options

stimulator_app = typer.Typer(no_args_is_help=True, add_completion=False)


@stimulator_app.command("run")
@bus_options()
def run(
    set_: Annotated[
        list[str] | None, typer.Option("--set", "-s", help="Setting override name=value.")
    ] = None,
    bus_config=None,
    log_level: Annotated[str, typer.Option(help="DEBUG, INFO, WARNING.")] = "INFO",
) -> None:
    """Run the stimulator service until SIGINT/SIGTERM (settings: TMSBOT_STIMULATOR_*)."""
    from tmsbot.services.cli import parse_sets, serve_as_process
    from tmsbot.services.stimulator.node import StimulatorService

    serve_as_process(StimulatorService, parse_sets(set_), bus_config, log_level)


@stimulator_app.command("check")
def check(
    protocol: Annotated[str, typer.Argument(help="itbs, rtms10, single, or a .toml/.json file")],
    intensity: Annotated[float, typer.Option(help="%MSO for a named protocol")] = 50.0,
    backend: Annotated[str, typer.Option(help="sim, magstim, magventure, external")] = "sim",
) -> None:
    """Check a protocol against a device's limits; exit 1 with the reason if it is refused."""
    from tmsbot.services.stimulator.config import StimulatorSettings
    from tmsbot.services.stimulator.node import device_limits, make_protocol
    from tmsbot.services.stimulator.protocols import check_device

    limits = device_limits(StimulatorSettings(backend=backend))
    try:
        p = make_protocol(protocol, intensity)
        check_device(p, limits)
    except ValueError as error:
        typer.echo(f"refused: {error}", err=True)
        raise typer.Exit(1) from error
    typer.echo(f"ok: {p.name} {p.n_pulses} pulses at {p.intensity_pct_mso:g} %MSO on {limits.name}")


@stimulator_app.command("export")
def export(
    recording: Annotated[Path, typer.Argument(help="An .mcap recording")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder")] = Path("."),
) -> None:
    """Write a recording's pulses as Localite TriggerMarkers XML, Brainsight samples and
    SimNIBS matsimnibs positions (in the tracker's head frame, millimetres)."""
    from tmsbot.services.recorder.pulse_report import pulses_from_recording
    from tmsbot.services.stimulator import export as ex

    pulses = pulses_from_recording(recording)
    out.mkdir(parents=True, exist_ok=True)
    for path in ex.write_all(pulses, out):
        typer.echo(f"wrote {path}")


@stimulator_app.command("emulate")
def emulate(
    device: Annotated[str, typer.Argument(help="magstim or magventure")],
    seconds: Annotated[float | None, typer.Option(help="Stop after S seconds.")] = None,
) -> None:
    """Run an emulated stimulator on a pseudo-terminal and print its port, for trying the
    backends by hand (``--set backend=magventure --set serial_port=PORT``). Magstim through
    magpy needs the port's RTS line, which a pty lacks: only in-process (the tests)."""
    import time

    from tmsbot.services.stimulator.emulators import (
        MagstimEmulator,
        MagVentureEmulator,
        PtyDevice,
    )

    if device not in ("magstim", "magventure"):
        raise typer.BadParameter(f"device must be magstim or magventure, got {device!r}")
    pty = PtyDevice(MagstimEmulator() if device == "magstim" else MagVentureEmulator())
    typer.echo(f"port={pty.path}", err=False)
    deadline = None if seconds is None else time.monotonic() + seconds
    try:
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        typer.echo(f"pulses={len(pty.emulator.pulses)}")
        pty.close()


def register(app: typer.Typer) -> None:
    app.add_typer(stimulator_app, name="stimulator", help="TMS pulses: run, check, export.")
