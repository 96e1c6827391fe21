"""`tmsbot kin`: forward and inverse kinematics of a UR arm from the command line, as JSON.

Negative numbers may be given as they are (``fk ur5 0 -1.57 0 -1.57 0 0``); ``--`` before the
positional numbers also works.
"""

from __future__ import annotations

import json
from typing import Annotated

import typer

kin_app = typer.Typer(
    help="UR3/UR5/UR10 kinematics (DH base, flange = tool0; metres, radians).",
    no_args_is_help=True,
)

# Click would read "-1.57" as an unknown short option; let it through as an argument instead.
_NUMBERS_OK = {"ignore_unknown_options": True}

Pose7 = tuple[float, float, float, float, float, float, float]
Joints6 = tuple[float, float, float, float, float, float]


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


@kin_app.command("fk", context_settings=_NUMBERS_OK)
def fk(
    model: Annotated[str, typer.Argument(help="ur3, ur5 or ur10")],
    q1: Annotated[float, typer.Argument(help="joint 1 (rad)")],
    q2: Annotated[float, typer.Argument(help="joint 2 (rad)")],
    q3: Annotated[float, typer.Argument(help="joint 3 (rad)")],
    q4: Annotated[float, typer.Argument(help="joint 4 (rad)")],
    q5: Annotated[float, typer.Argument(help="joint 5 (rad)")],
    q6: Annotated[float, typer.Argument(help="joint 6 (rad)")],
) -> None:
    """Print the flange pose for joint angles: T_base_flange, position_m, quaternion_xyzw."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from tmsbot import robot

    q = [q1, q2, q3, q4, q5, q6]
    try:
        T = robot.forward(np.array(q), model)
    except ValueError as exc:
        _fail(str(exc))
    out = {
        "model": model.lower(),
        "q_rad": q,
        "T_base_flange": T.tolist(),
        "position_m": T[:3, 3].tolist(),
        "quaternion_xyzw": Rotation.from_matrix(T[:3, :3]).as_quat().tolist(),
    }
    typer.echo(json.dumps(out))


@kin_app.command("ik", context_settings=_NUMBERS_OK)
def ik(
    model: Annotated[str, typer.Argument(help="ur3, ur5 or ur10")],
    pose: Annotated[Pose7, typer.Option("--pose", help="x y z (m) qx qy qz qw of the flange")],
    current: Annotated[
        Joints6 | None,
        typer.Option("--current", help="current q1..q6 (rad) for the nearest pick; zeros if unset"),
    ] = None,
) -> None:
    """Print every analytic solution for a flange pose and the one nearest --current.

    Exits with code 1 when the pose is out of reach (no solution), 2 on bad input.
    """
    import numpy as np
    from scipy.spatial.transform import Rotation

    from tmsbot import robot

    x, y, z, *quat = pose
    norm = float(np.linalg.norm(quat))
    if not np.isfinite(norm) or abs(norm - 1.0) > 1e-3:
        _fail(f"quaternion must be unit length (within 1e-3), got norm {norm:.6g}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.array(quat) / norm).as_matrix()
    T[:3, 3] = (x, y, z)
    q_current = np.zeros(6) if current is None else np.array(current, dtype=float)
    try:
        solutions = robot.inverse(T, model)
        best = robot.nearest(T, q_current, model)
    except ValueError as exc:
        _fail(str(exc))
    out = {
        "model": model.lower(),
        "position_m": [x, y, z],
        "quaternion_xyzw": (np.array(quat) / norm).tolist(),
        "solutions_rad": solutions.tolist(),
        "current_rad": q_current.tolist(),
        "nearest_rad": None if best is None else best.tolist(),
    }
    typer.echo(json.dumps(out))
    if best is None:
        raise typer.Exit(code=1)
