"""``tmsbot plan``: load a head model and planned targets, check them, print the plan as JSON.

Exit codes: 0 the plan is usable; 2 a file could not be read or a target was refused (the
reason on stderr, nothing written).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def _vector(text: str | None, what: str) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(x) for x in text.replace(";", ",").split(",")]
    except ValueError as exc:
        raise typer.BadParameter(f"{what} must be three numbers 'x,y,z', got {text!r}") from exc
    if len(values) != 3:
        raise typer.BadParameter(f"{what} must be three numbers 'x,y,z', got {text!r}")
    return values


def plan_summary(
    head_model: Path,
    target_file: Path | None = None,
    side: str | None = None,
    cortex: list[float] | None = None,
    handle: list[float] | None = None,
    offset_mm: float = 4.0,
    depth_mm: float = 20.0,
    step: int = 1,
) -> tuple[dict, list]:
    """The plan as a JSON-able dict, and its checked targets.

    Raises
    ------
    ValueError
        A file that cannot be read, a refused target (``TargetRefusedError``).
    """
    import numpy as np

    from tmsbot.services.navigator.head_files import load_head_model
    from tmsbot.services.navigator.head_model import face_check
    from tmsbot.services.navigator.targets import (
        checked,
        load_targets,
        target_depth_point,
        target_from_cortical_point,
    )

    scalp = load_head_model(head_model, step_size=step)
    face = face_check(scalp)
    targets = load_targets(target_file) if target_file is not None else []
    if cortex is not None:
        if handle is None:
            raise ValueError("a cortical point needs a handle direction (--handle x,y,z)")
        targets.append(
            target_from_cortical_point(scalp, np.array(cortex), np.array(handle), offset_mm)
        )
    if not targets:
        raise ValueError("no target: give a target file or --cortex with --handle")
    targets = checked(targets, scalp, side)
    summary = {
        "head_model": {
            "source": scalp.source,
            "vertices": len(scalp.vertices_mm),
            "triangles": len(scalp.triangles),
            "extent_mm": np.round(scalp.extent_mm, 1).tolist(),
            "centre_mm": np.round(scalp.centre_mm, 1).tolist(),
            "face": {
                "has_nose": face.has_nose,
                "nose_protrusion_mm": (
                    round(float(face.nose_protrusion_mm), 1)
                    if np.isfinite(face.nose_protrusion_mm)
                    else None
                ),
                "defaced": face.defaced,
                "has_forehead": face.has_forehead,
                "usable_for_registration": face.usable,
            },
        },
        "targets": [
            {
                "name": t.name,
                "source": t.source,
                "matsimnibs": np.asarray(t.matsimnibs).tolist(),
                "checks": {
                    k: (round(v, 2) if isinstance(v, float) else v) for k, v in t.checks.items()
                },
                f"cortex_{depth_mm:g}mm_below": np.round(
                    target_depth_point(t.matsimnibs, depth_mm), 2
                ).tolist(),
            }
            for t in targets
        ],
    }
    return summary, targets


def register(app: typer.Typer) -> None:
    """Add ``plan`` to the main ``tmsbot`` app."""

    @app.command()
    def plan(
        head_model: Annotated[
            Path | None,
            typer.Argument(
                help="Head model: SimNIBS .msh, STL/OBJ/PLY/GIfTI, T1 NIfTI (default: "
                "TMSBOT_NAVIGATOR_HEAD_MODEL)."
            ),
        ] = None,
        target_file: Annotated[
            Path | None,
            typer.Argument(
                help="Planned targets: matsimnibs .json/.csv, SimNIBS .mat, Localite .xml, "
                "Brainsight .txt, ANT .mrk, InVesalius .mkss (default: "
                "TMSBOT_NAVIGATOR_TARGET_FILE)."
            ),
        ] = None,
        side: Annotated[
            str | None,
            typer.Option(
                help="Hemisphere every target must be on (left, right); default: "
                "from each target's name (C3 left, C4 right)."
            ),
        ] = None,  # fmt: skip
        cortex: Annotated[
            str | None, typer.Option(help="A cortical point 'x,y,z' (RAS mm) to target.")
        ] = None,
        handle: Annotated[
            str | None, typer.Option(help="Handle direction 'x,y,z' (RAS) for --cortex.")
        ] = None,
        offset_mm: Annotated[
            float | None,
            typer.Option(help="Coil centre out from the scalp for --cortex (mm; default 4)."),
        ] = None,
        out: Annotated[
            Path | None, typer.Option(help="Write the checked targets as matsimnibs JSON.")
        ] = None,
    ) -> None:
        """Load a head model and planned targets, check every target, print the plan."""
        from tmsbot.services.navigator.config import NavigatorSettings

        settings = NavigatorSettings()
        head_model = head_model or settings.head_model
        if head_model is None:
            typer.echo("error: no head model (argument or TMSBOT_NAVIGATOR_HEAD_MODEL)", err=True)
            raise typer.Exit(code=2)
        if target_file is None and cortex is None:
            target_file = settings.target_file
        try:
            summary, targets = plan_summary(
                head_model,
                target_file,
                side or settings.expected_side,
                _vector(cortex, "--cortex"),
                _vector(handle, "--handle"),
                settings.coil_offset_mm if offset_mm is None else offset_mm,
                settings.tre_depth_mm,
                settings.marching_cubes_step,
            )
        except ValueError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(code=2) from exc
        if out is not None:
            from tmsbot.services.navigator.target_formats import matsimnibs

            matsimnibs.write(out, [(t.name, t.matsimnibs) for t in targets])
            summary["written"] = str(out)
        typer.echo(json.dumps(summary, indent=1))
