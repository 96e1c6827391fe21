"""``tmsbot evaluate`` and ``tmsbot calibrate robots`` (heavy imports inside the commands)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def evaluate(
    recording: Annotated[Path, typer.Argument(help="The run's MCAP recording.")],
    robots: Annotated[Path, typer.Option(help="robots.json (tmsbot calibrate robots).")],
    calibration: Annotated[
        Path | None, typer.Option(help="The camera calibration, for the head tracker's error.")
    ] = None,
    out: Annotated[Path | None, typer.Option(help="Write the JSON here (else stdout).")] = None,
    stamp_sigma_ms: Annotated[
        float | None,
        typer.Option(
            help="1-sigma of the phantom log's stamps against the coil's (ms); default: the "
            "evaluation's STAMP_SIGMA_MS (3 ms, services/evaluation/evaluate.py)."
        ),
    ] = None,
) -> None:
    """The coil's error relative to the phantom head from the recording and the calibrations
    only (never the simulator's truth): RMS, max, lag, moving vs at rest, with its predicted
    uncertainty. Exits 2 when the input is refused (clock offset, gaps, another robot model)."""
    import numpy as np

    from tmsbot.schemas import CalibrationResult
    from tmsbot.services.evaluation import robots_file
    from tmsbot.services.evaluation.judge import judge
    from tmsbot.services.evaluation.recording import read_recording

    try:
        cal = robots_file.load(robots)
        T_base_cam = None
        if calibration is not None:
            data = json.loads(Path(calibration).read_text())
            T_base_cam = CalibrationResult.model_validate(data.get("result", data)).T_base_cam
            T_base_cam = np.asarray(T_base_cam.to_matrix())
        if not recording.exists():
            raise ValueError(f"recording {recording} does not exist")
    except (ValueError, OSError) as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(1) from None
    given = {} if stamp_sigma_ms is None else {"stamp_sigma_ms": stamp_sigma_ms}
    result = judge(read_recording(recording), cal, T_base_cam, **given)
    result["recording"] = str(recording)
    text = json.dumps(result, indent=1)
    if out is None:
        typer.echo(text)
    else:
        out.write_text(text + "\n")
        coil = result.get("coil_error") or {}
        typer.echo(
            f"wrote {out}: "
            + (
                f"coil {coil['position']['rms_mm']} mm / {coil['orientation']['rms_deg']} deg RMS"
                if result["evaluated"]
                else f"refused: {result['refused']}"
            )
        )
    if not result["evaluated"]:
        typer.echo(f"refused: {result['refused']}", err=True)
        raise typer.Exit(2)


def robots(
    touches: Annotated[Path, typer.Argument(help="The touch session (tmsbot-touches/1 JSON).")],
    out: Annotated[Path, typer.Option(help="robots.json to write.")] = Path("robots.json"),
) -> None:
    """T_base_phantombase and the phantom's T_flange_head from the coil robot's pointer touching
    the marks on the phantom at several phantom poses, with their covariance; refuses a pose set
    that cannot determine them (exit 2, the reason said)."""
    from tmsbot.services.evaluation.calibrate import DegeneratePosesError, solve_touches
    from tmsbot.services.evaluation.robots_file import save

    try:
        session = json.loads(touches.read_text())
        solution = solve_touches(session)
    except DegeneratePosesError as error:
        typer.echo(f"refused: {error}", err=True)
        raise typer.Exit(2) from None
    except (ValueError, OSError) as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(1) from None
    save(out, solution.calibration, {"solve": solution.summary()})
    typer.echo(json.dumps({"wrote": str(out), **solution.summary()}))


def register(app: typer.Typer, calibrate_app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)
    calibrate_app.command("robots")(robots)
