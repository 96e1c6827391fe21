"""``tmsbot calibrate``: hand-eye on the live rig, offline solve of pairs, intrinsics, show.

Heavy imports (numpy, cv2, the bus) happen inside the commands.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from pathlib import Path
from typing import Annotated

import typer

from tmsbot.services.cli_options import bus_options

calibrate_app = typer.Typer(
    help="Calibrate the camera (intrinsics) and the robot-camera transform (hand-eye).",
    no_args_is_help=True,
    add_completion=False,
)

SetOpt = Annotated[
    list[str] | None, typer.Option("--set", "-s", help="Calibrator setting name=value.")
]
WantMm = Annotated[
    float | None, typer.Option("--want-mm", help="Wanted 1-sigma base->camera accuracy, mm.")
]
WantDeg = Annotated[
    float | None, typer.Option("--want-deg", help="Wanted 1-sigma base->camera accuracy, deg.")
]


def _settings(sets: list[str] | None, want_mm: float | None, want_deg: float | None, **extra):
    from tmsbot.services.calibrator.config import CalibratorSettings
    from tmsbot.services.cli import parse_sets

    overrides = parse_sets(sets)
    if want_mm is not None:
        overrides["want_mm"] = want_mm
    if want_deg is not None:
        overrides["want_deg"] = want_deg
    overrides.update({k: v for k, v in extra.items() if v is not None})
    return CalibratorSettings(**overrides)


def summary(result, warning: str | None = None, extra: dict | None = None) -> dict:
    """The figures a person wants from a CalibrationResult, as a JSON-ready dict."""
    out = {
        "version": result.version,
        "created": result.created_iso,
        "robot_id": result.robot_id,
        "camera_id": result.camera_id,
        "n_poses": result.n_poses,
        "T_base_cam": {
            "position_m": [round(x, 6) for x in result.T_base_cam.position_m],
            "orientation_xyzw": [round(x, 7) for x in result.T_base_cam.orientation_xyzw],
        },
        "T_flange_marker": {
            "position_m": [round(x, 6) for x in result.T_flange_marker.position_m],
            "orientation_xyzw": [round(x, 7) for x in result.T_flange_marker.orientation_xyzw],
        },
        "sigma_T_base_cam_mm_deg": [round(x, 4) for x in result.sigma_T_base_cam],
        "sigma_T_flange_marker_mm_deg": [round(x, 4) for x in result.sigma_T_flange_marker],
        "train": json.loads(result.train.to_json()),
        "test": json.loads(result.test.to_json()),
        "method": result.method,
        "data_file": result.data_file,
        "warning": warning,
    }
    if result.intrinsics is not None:
        out["intrinsics"] = json.loads(result.intrinsics.to_json())
    return out | (extra or {})


def solve_figures(result) -> dict:
    """What a handeye.HandEyeResult adds to :func:`summary`: outliers, checks, noise found."""
    import numpy as np

    return {
        "spread_deg": round(result.spread.rotation_spread_deg, 2),
        "outlier_poses": np.nonzero(~result.inlier)[0].tolist(),
        "heldout_folds": result.folds,
        "screw_mismatch_deg": round(result.screw_mismatch_deg, 4),
        "axis_mismatch_deg": round(result.axis_mismatch_deg, 4),
        "max_rigidity_deviation": float(f"{result.max_rigidity_deviation:.3g}"),
        "noise_family": result.noise_family,
        "noise_sigma_cam_mm_deg": [
            round(float(x), 4)
            for x in np.concatenate(
                [
                    np.sqrt(np.diag(result.noise_cov)[:3]),
                    np.degrees(np.sqrt(np.diag(result.noise_cov)[3:])),
                ]
            )
        ],
        "qr24_T_base_cam_position_m": [round(x, 6) for x in result.Y_qr24[:3, 3].tolist()],
    }


def _print_prediction(result) -> None:
    import math

    s = result.sigma_T_base_cam
    typer.echo(
        f"predicted base->camera 1-sigma: {math.hypot(*s[:3]):.3f} mm, "
        f"{math.hypot(*s[3:]):.4f} deg (x y z: {s[0]:.3f} {s[1]:.3f} {s[2]:.3f} mm, "
        f"{s[3]:.4f} {s[4]:.4f} {s[5]:.4f} deg); fit on all {result.n_poses} poses, residual RMS "
        f"{result.train.rms_mm:.3f} mm {result.train.rms_deg:.4f} deg; held-out (k-fold) RMS "
        f"{result.test.rms_mm:.3f} mm {result.test.rms_deg:.4f} deg",
        err=True,
    )


@calibrate_app.command()
@bus_options()
def handeye(
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Calibration file (default: setting).")
    ] = None,
    intrinsics: Annotated[
        bool, typer.Option(help="Calibrate intrinsics from the same views first.")
    ] = False,
    seed: Annotated[int, typer.Option(help="Seed of the pose draw and split.")] = 0,
    want_mm: WantMm = None,
    want_deg: WantDeg = None,
    set_: SetOpt = None,
    bus_config=None,
) -> None:
    """Collect poses on the live rig over the bus, solve, print and save the calibration.

    Needs the ik-solver, robot-driver and camera running (the simulator or the real rig) and the
    board on the flange. Exit code 1 with the reason when no calibration could be made.
    """
    from tmsbot.services.bus import Bus
    from tmsbot.services.calibrator import procedure
    from tmsbot.services.calibrator.node import run_and_save
    from tmsbot.services.calibrator.result_file import load
    from tmsbot.services.calibrator.rig_bus import BusRig
    from tmsbot.services.service import configure_logging

    configure_logging("INFO")
    settings = _settings(set_, want_mm, want_deg, calibration_file=out)
    version = 1
    if settings.calibration_path().exists():
        with contextlib.suppress(ValueError):
            version = load(settings.calibration_path())[0].version + 1

    async def main():
        async with Bus(bus_config, "calibrate") as bus:
            bus_rig = BusRig(bus, settings)
            await asyncio.sleep(0.5)  # let subscriptions meet their publishers
            return await run_and_save(
                bus_rig, settings, seed, intrinsics=intrinsics, version=version
            )

    try:
        outcome, result = asyncio.run(main())
    except procedure.CalibrationError as error:
        typer.echo(f"calibration failed: {error}", err=True)
        raise typer.Exit(1) from error
    extra = solve_figures(outcome.result)
    if outcome.intrinsics is not None:
        extra["intrinsics_rms_px"] = round(outcome.intrinsics.rms_px, 4)
    typer.echo(json.dumps(summary(result, outcome.warning, extra), indent=1))
    _print_prediction(result)
    if outcome.warning:
        typer.echo(f"WARNING: {outcome.warning}", err=True)
    typer.echo(f"written {result.data_file}", err=True)


FormOpt = Annotated[
    str,
    typer.Option(help="Pose file form: auto, matrix4, rows16, ur, quat, opencv (see pose_files)."),
]
UnitsOpt = Annotated[
    str | None, typer.Option(help="Translation units of that file: m or mm (default --units).")
]


@calibrate_app.command()
def solve(
    file: Annotated[
        Path | None,
        typer.Argument(help="tmsbot pairs or calibration file (or give --robot and --camera)."),
    ] = None,
    robot: Annotated[
        Path | None,
        typer.Option(help="Robot pose file: T_base_flange per line/block (--invert-robot if not)."),
    ] = None,
    camera: Annotated[
        Path | None,
        typer.Option(help="Camera pose file: T_cam_marker, same order (--invert-camera if not)."),
    ] = None,
    robot_form: FormOpt = "auto",
    camera_form: FormOpt = "auto",
    units: Annotated[str, typer.Option(help="Translation units of both files: m or mm.")] = "m",
    robot_units: UnitsOpt = None,
    camera_units: UnitsOpt = None,
    invert_robot: Annotated[
        bool, typer.Option(help="The robot file lists T_flange_base (base2gripper).")
    ] = False,
    invert_camera: Annotated[
        bool, typer.Option(help="The camera file lists T_marker_cam (cam2target).")
    ] = False,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Write a calibration file here.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the k-fold held-out split.")] = 0,
    robot_id: Annotated[str, typer.Option()] = "unknown",
    camera_id: Annotated[str, typer.Option()] = "unknown",
    want_mm: WantMm = None,
    want_deg: WantDeg = None,
    set_: SetOpt = None,
) -> None:
    """Solve recorded pose pairs (M_i = T_base_flange, N_i = T_cam_marker) offline.

    Either a tmsbot pairs/calibration file, or two pose files of the same length in any of the
    forms pose_files reads (4x4 blocks, 16 numbers a line, UR p[...], x y z qx qy qz qw, OpenCV
    YAML/JSON). The calibration is fitted on every pose; the held-out error is k-fold.
    """
    import datetime

    from tmsbot.schemas import now_ns
    from tmsbot.services.calibrator import pose_files, procedure, result_file

    settings = _settings(set_, want_mm, want_deg)
    if (file is None) == (robot is None or camera is None):
        raise typer.BadParameter("give either FILE or both --robot and --camera")
    source = str(file) if file is not None else f"{robot} + {camera}"
    try:
        if file is not None:
            pairs = result_file.load_pairs(file)
        else:
            M = pose_files.read_poses(
                robot, robot_form, units=robot_units or units, invert_poses=invert_robot
            )
            N = pose_files.read_poses(
                camera, camera_form, units=camera_units or units, invert_poses=invert_camera
            )
            if len(M) != len(N):
                raise ValueError(f"{robot} has {len(M)} poses, {camera} {len(N)}")
            pairs = result_file.PosePairs(M=M, N=N)
        result, warning = procedure.solve_pairs(
            pairs.M, pairs.N, settings, rng_seed=seed, N_cov=pairs.N_cov
        )
    except (ValueError, OSError) as error:
        typer.echo(f"cannot solve {source}: {error}", err=True)
        raise typer.Exit(1) from error
    stamp = now_ns()
    message = result_file.calibration_result(
        result,
        stamp_ns=stamp,
        created_iso=datetime.datetime.fromtimestamp(stamp / 1e9, datetime.UTC).isoformat(),
        robot_id=robot_id,
        camera_id=camera_id,
        data_file=str(out) if out else source,
    )
    if out is not None:
        result_file.save(out, message, pairs)
    typer.echo(json.dumps(summary(message, warning, solve_figures(result)), indent=1))
    _print_prediction(message)
    if warning:
        typer.echo(f"WARNING: {warning}", err=True)


@calibrate_app.command("intrinsics")
@bus_options(mode=False, listen=False)
def intrinsics_cmd(
    images: Annotated[
        list[Path] | None, typer.Argument(help="PNG images of the board; none: live camera/ir.")
    ] = None,
    views: Annotated[int, typer.Option(help="Live: views to collect.")] = 15,
    interval_s: Annotated[float, typer.Option(help="Live: seconds between views.")] = 1.0,
    set_: SetOpt = None,
    bus_config=None,
) -> None:
    """Camera intrinsics (Zhang) from board images: PNG files, or views of the live IR key.

    Live: move the board between views; a view where the board is not found is skipped.
    """
    import numpy as np

    from tmsbot.services.calibrator import board as bd
    from tmsbot.services.calibrator.intrinsics import calibrate_intrinsics

    settings = _settings(set_, None, None)
    board = bd.Checkerboard(
        settings.board_cols_inner, settings.board_rows_inner, settings.board_square_m
    )
    found: list[np.ndarray] = []
    size: tuple[int, int] | None = None
    skipped: list[str] = []
    if images:
        import cv2

        for path in images:
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise typer.BadParameter(f"cannot read image {path}")
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            size = (img.shape[1], img.shape[0])
            uv = bd.find_corners(img, board)
            if uv is None:
                skipped.append(str(path))
            else:
                found.append(uv)
    else:
        from tmsbot.schemas import InfraredFrame
        from tmsbot.services.bus import Bus

        async def collect():
            nonlocal size
            async with Bus(bus_config, "calibrate") as bus:
                sub = bus.subscribe("camera/ir", InfraredFrame)
                while len(found) < views:
                    frame = await sub.get(timeout=settings.frame_timeout_s)
                    img = frame.to_array()
                    size = (img.shape[1], img.shape[0])
                    uv = await asyncio.to_thread(bd.find_corners, img, board)
                    if uv is None:
                        skipped.append(f"frame seq {frame.header.seq}")
                    else:
                        found.append(uv)
                        typer.echo(f"view {len(found)}/{views}", err=True)
                    await asyncio.sleep(interval_s)

        asyncio.run(collect())
    try:
        result = calibrate_intrinsics(found, board, size or (0, 0))
    except ValueError as error:
        typer.echo(f"intrinsics failed: {error} ({len(skipped)} views without board)", err=True)
        raise typer.Exit(1) from error
    typer.echo(
        json.dumps(
            {
                "width": size[0],
                "height": size[1],
                "fx": result.K[0, 0],
                "fy": result.K[1, 1],
                "cx": result.K[0, 2],
                "cy": result.K[1, 2],
                "distortion": result.dist.tolist(),
                "rms_px": result.rms_px,
                "per_view_rms_px": result.per_view_rms_px.round(4).tolist(),
                "views": len(found),
                "skipped": skipped,
            },
            indent=1,
        )
    )


@calibrate_app.command("depth")
@bus_options(mode=False, listen=False)
def depth_cmd(
    out: Annotated[Path, typer.Argument(help="Depth-correction JSON file to write.")],
    views: Annotated[int, typer.Option(help="Board views to collect.")] = 40,
    frames: Annotated[int, typer.Option(help="Frames a view (the board held still).")] = 4,
    interval_s: Annotated[float, typer.Option(help="Seconds between views.")] = 2.0,
    knot_spacing_m: Annotated[float, typer.Option(help="B-spline knot spacing, m.")] = 0.08,
    outside: Annotated[str, typer.Option(help="Beyond the range: clamp, raw or drop.")] = "clamp",
    set_: SetOpt = None,
    bus_config=None,
) -> None:
    """Depth correction of the live camera from views of a flat board on camera/ir and
    camera/depth.

    Hold the board still for each view and move it between views over the whole working
    distance (e.g. 0.6-1.6 m), tilted a little and across the image; the calibrated range is
    the one the views span. The board is the calibrator's (``--set board_square_m=...`` etc.;
    a large one, 60 mm squares, fixes its distance from its corners best). Run it with the
    camera's ``depth_correction_file`` unset: the raw depth is what is calibrated.
    """
    import numpy as np

    from tmsbot.services.calibrator import board as bd
    from tmsbot.services.calibrator import depth_correction as dc

    settings = _settings(set_, None, None)
    board = bd.Checkerboard(
        settings.board_cols_inner, settings.board_rows_inner, settings.board_square_m
    )
    measured: list[np.ndarray] = []
    true: list[np.ndarray] = []
    skipped: list[str] = []
    camera_id = ""

    async def collect():
        nonlocal camera_id
        from tmsbot.schemas import DepthFrame, InfraredFrame
        from tmsbot.services.bus import Bus

        async with Bus(bus_config, "calibrate") as bus:
            # Newest frame wins: a view is the frames after the wait, not those queued in it.
            ir_sub = bus.subscribe("camera/ir", InfraredFrame, latest=True)
            depth_sub = bus.subscribe("camera/depth", DepthFrame, latest=True)
            timeout = settings.frame_timeout_s
            while len(measured) < views:
                irs = [(await ir_sub.get(timeout=timeout)).to_array() for _ in range(frames)]
                depth_frames = [await depth_sub.get(timeout=timeout) for _ in range(frames)]
                intr = depth_frames[-1].intrinsics
                if intr is None:
                    skipped.append("depth frame without intrinsics")
                    continue
                camera_id = intr.camera_id
                K = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1.0]])
                got = await asyncio.to_thread(
                    dc.board_depth_samples, np.stack(irs),
                    np.stack([f.to_array() for f in depth_frames]), K, board,
                )  # fmt: skip
                if isinstance(got, str):
                    skipped.append(got)
                else:
                    measured.append(got.measured_m)
                    true.append(got.true_m)
                    typer.echo(
                        f"view {len(measured)}/{views} at {float(np.median(got.true_m)):.3f} m",
                        err=True,
                    )
                await asyncio.sleep(interval_s)

    try:
        asyncio.run(collect())
        if not measured:
            raise ValueError(f"no usable view ({len(skipped)} skipped)")
        corr = dc.fit_depth_correction(
            np.concatenate(measured), np.concatenate(true), camera_id,
            knot_spacing_m=knot_spacing_m, outside=outside,  # type: ignore[arg-type]
            n_views=len(measured), source=f"live: {len(measured)} views of the board",
        )  # fmt: skip
    except (ValueError, TimeoutError) as error:
        typer.echo(f"depth calibration failed: {error!r} (skipped: {skipped[:3]})", err=True)
        raise typer.Exit(1) from error
    _save_and_echo(out, corr, {"views_used": len(measured), "views_skipped": skipped})


def _save_and_echo(out: Path, corr, extra: dict) -> None:
    """Write a depth correction to ``out`` and print its summary (JSON) with ``extra``."""
    from tmsbot.services.common.depth_correction import save

    save(out, corr)
    summary = {
        "file": str(out),
        "camera_id": corr.camera_id,
        "range_m": [round(corr.z_min_m, 4), round(corr.z_max_m, 4)],
        "outside": corr.outside,
        "fit": corr.fit,
    }
    typer.echo(json.dumps(summary | extra, indent=1))


@calibrate_app.command("depth-sim")
def depth_sim_cmd(
    out: Annotated[Path, typer.Argument(help="Depth-correction JSON file to write.")],
    noise: Annotated[str, typer.Option(help="Simulator sensor profile (the 'device').")] = (
        "nominal"
    ),
    views: Annotated[int, typer.Option(help="Board views.")] = 160,
    frames: Annotated[int, typer.Option(help="Frames a view.")] = 4,
    z_min_m: Annotated[float, typer.Option(help="Nearest board centre, m.")] = 0.55,
    z_max_m: Annotated[float, typer.Option(help="Farthest board centre, m.")] = 1.65,
    seed: Annotated[int, typer.Option(help="Scene and noise seed.")] = 9001,
    camera_id: Annotated[str, typer.Option(help="Camera id stored in the file.")] = (
        "sim-kinect-v2"
    ),
    outside: Annotated[str, typer.Option(help="Beyond the range: clamp, raw or drop.")] = "clamp",
) -> None:
    """Depth correction of the simulated Kinect: a flat board rendered at many distances.

    A standalone collection in the simulator (``sim/depth_calibration.py``), not the
    live hand-eye procedure; the file it writes is what the camera's
    ``depth_correction_file`` reads.
    """
    from tmsbot.services.common.simulator import SimulatorMissingError, simulator_attr

    try:
        calibrate_depth_sim = simulator_attr("depth_calibration", "calibrate_depth_sim")
    except SimulatorMissingError as error:
        typer.echo(f"this command needs the simulator: {error}", err=True)
        raise typer.Exit(1) from error
    try:
        corr, report = calibrate_depth_sim(
            noise, n_views=views, frames_per_view=frames, z_range_m=(z_min_m, z_max_m),
            seed=seed, camera_id=camera_id, outside=outside,  # type: ignore[arg-type]
        )  # fmt: skip
    except ValueError as error:
        typer.echo(f"depth calibration failed: {error}", err=True)
        raise typer.Exit(1) from error
    _save_and_echo(out, corr, report)


@calibrate_app.command()
def show(
    file: Annotated[Path, typer.Argument(help="Calibration file.")],
    pairs: Annotated[bool, typer.Option(help="Print the per-pose diagnostics too.")] = False,
) -> None:
    """Print a calibration file's result, and how its poses went."""
    from tmsbot.services.calibrator import result_file

    try:
        result, data = result_file.load(file)
    except (ValueError, OSError) as error:
        typer.echo(f"cannot read {file}: {error}", err=True)
        raise typer.Exit(1) from error
    counts: dict[str, int] = {}
    for d in data.diagnostics:
        counts[d.get("status", "?")] = counts.get(d.get("status", "?"), 0) + 1
    extra = {"pairs": len(data.M), "poses_tried": counts}
    if pairs:
        extra["diagnostics"] = data.diagnostics
    typer.echo(json.dumps(summary(result, None, extra), indent=1))
