"""``tmsbot record``, ``tmsbot play`` and ``tmsbot report``: the recorder's commands."""

import asyncio
import json
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer


def report_file(
    file: Path,
    plots: Path | None = None,
    html: Path | None = None,
    on_admitted: Callable[[str, int, bytes], object] | None = None,
) -> dict:
    """The report of a recording, with its ``file`` section; PNG plots into ``plots`` and one
    ``report.html`` (summary table and plots inline) at ``html`` (needs ``plots``).
    ``on_admitted``: also called ``(key, log_time_ns, payload)`` for every message the report's
    one pass admitted (the demo's navigation section: ``NavigationCollector.passing``)."""
    from tmsbot.services.recorder import pulse_report
    from tmsbot.services.recorder.reader import RecordingReader
    from tmsbot.services.recorder.report import summarise
    from tmsbot.services.recorder.report_data import collect

    reader = RecordingReader(file)
    stimulation = pulse_report.PulseCollector()

    def admitted(key: str, log_time_ns: int, payload: bytes) -> None:
        stimulation.passing(key, log_time_ns, payload)
        if on_admitted is not None:
            on_admitted(key, log_time_ns, payload)

    data = collect(
        ((m.key, m.log_time_ns, m.payload, m.publisher) for m in reader.messages()),
        on_admitted=admitted,
    )
    result = summarise(data)
    pulses, states, truth = stimulation.messages()
    if pulses or states:
        result["pulses"] = pulse_report.pulse_summary(pulses, states, truth)
    result["file"] = {
        "path": str(file),
        "size_mb": round(file.stat().st_size / 1e6, 3),
        "chunks": reader.chunks,
        "finished": reader.finished,
        "truncated": reader.truncated,
        "truncation": reader.error,
        "metadata": reader.metadata,
    }
    if plots is not None:
        from tmsbot.services.recorder.plots import write_plots

        pngs = write_plots(data, plots)
        if pulses:
            pngs.append(pulse_report.plot_pulses(pulses, Path(plots) / "pulses.png"))
        result["file"]["plots"] = [str(p) for p in pngs]
        if html is not None:
            from tmsbot.services.recorder.plots import write_html

            result["file"]["html"] = str(html)
            write_html(result, pngs, html)
    return result


def register(app: typer.Typer) -> None:
    """Add ``record``, ``play`` and ``report`` to the main ``tmsbot`` app."""
    from tmsbot.services.cli import parse_sets, serve_as_process
    from tmsbot.services.cli_options import bus_options

    @app.command()
    @bus_options()
    def record(
        out: Annotated[
            Path | None, typer.Option("--out", "-o", help="Output .mcap (default: recordings/).")
        ] = None,
        duration: Annotated[
            float | None, typer.Option("--duration", "-d", help="Stop after S seconds.")
        ] = None,
        set_: Annotated[
            list[str] | None, typer.Option("--set", "-s", help="Recorder setting name=value.")
        ] = None,
        bus_config=None,
        log_level: Annotated[str, typer.Option(help="DEBUG, INFO, WARNING.")] = "INFO",
    ) -> None:
        """Record every key (tmsbot/**) to an MCAP file until SIGINT/SIGTERM or --duration."""
        from tmsbot.services.recorder.node import RecorderService

        overrides = parse_sets(set_)
        if out is not None:
            overrides["path"] = out
        if duration is not None:
            overrides["duration_s"] = duration
        serve_as_process(RecorderService, overrides, bus_config, log_level)

    @app.command()
    @bus_options()
    def play(
        file: Annotated[Path, typer.Argument(help="Recording (.mcap).", exists=True)],
        rate: Annotated[float, typer.Option(help="Speed factor; 0 = as fast as possible.")] = 1.0,
        keys: Annotated[
            list[str] | None,
            typer.Option("--keys", "-k", help="Glob on key or registry name (repeat)."),
        ] = None,
        skip_truth: Annotated[
            bool, typer.Option("--skip-truth", help="Leave out sim/truth/** keys.")
        ] = False,
        remap_rig: Annotated[
            str | None, typer.Option("--remap-rig", help="Publish under this rig.")
        ] = None,
        bus_config=None,
    ) -> None:
        """Republish a recording on the bus with its original timing (scaled by --rate)."""
        from tmsbot.services.bus import Bus
        from tmsbot.services.recorder.play import play as play_file
        from tmsbot.services.service import configure_logging

        configure_logging("INFO")

        async def main():
            async with Bus(bus_config, service="play") as bus:
                return await play_file(file, bus, rate, keys, skip_truth=skip_truth, rig=remap_rig)

        stats = asyncio.run(main())
        typer.echo(
            json.dumps(
                {
                    "published": stats.published,
                    "skipped": stats.skipped,
                    "duration_s": round(stats.duration_s, 3),
                    "truncated": stats.truncated,
                    "per_key": stats.per_key,
                }
            )
        )

    @app.command()
    def report(
        file: Annotated[Path, typer.Argument(help="Recording (.mcap).", exists=True)],
        json_out: Annotated[
            Path | None, typer.Option("--json", help="Also write the report here.")
        ] = None,
        plots: Annotated[
            Path | None,
            typer.Option("--plots", help="Write PNG figures and report.html into this folder."),
        ] = None,
    ) -> None:
        """Rates, gaps, per-stage latency, head and coil error of a recording (JSON on stdout)."""
        from tmsbot.services.recorder.report import report_json

        result = report_file(file, plots, None if plots is None else plots / "report.html")
        text = report_json(result)
        if json_out is not None:
            json_out.parent.mkdir(parents=True, exist_ok=True)
            json_out.write_text(text + "\n")
        typer.echo(text)

    from tmsbot.services.recorder.export_ros2 import register as register_export_ros2

    register_export_ros2(app)
