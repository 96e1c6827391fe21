"""The lab's acceptance test in simulation (``make demo-phantom``): the phantom head on its robot,
the robot-to-robot calibration from touches, a demo run per motion profile with the phantom's
joint log recorded, ``tmsbot evaluate`` on each recording beside the truth-based report.

Writes ``OUT/acceptance.json`` (and per profile ``OUT/<profile>/``: the demo's run.mcap,
report.json, evaluation.json). The evaluation reads the recording and ``robots.json`` only; the
comparison with ``sim/truth`` is this script's, not the evaluation's.

Run: ``python -m tmsbot.sim.phantom_acceptance --out out/phantom [--duration 60]
[--profiles sudden_turns,random_smooth,...] [--calibration calibration.json]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

#: The motion profiles of the acceptance test: the seed's "unknown movements" are the seeded
#: random profile (``random_smooth`` with a seed the compensator was never tuned on).
PROFILES = ("sudden_turns", "random_smooth", "breathing", "drift", "turn_12deg", "nod_8deg")
#: The random profile's seed for the acceptance run (the demo's default is 0).
UNSEEN_SEED = 33
#: Agreement wanted between the evaluation and the truth (issue 33).
AGREE_MM, AGREE_DEG = 0.3, 0.2


def target_in_head(target: str = "c3", gap_mm: float = 5.0) -> np.ndarray:
    """The target the simulator's operator teaches, in the head's frame: as ``SimService``."""
    from tmsbot.sim.head_library import head_shape

    T = head_shape("average", seed=0).scalp_target(target)
    gap = np.eye(4)
    gap[2, 3] = -gap_mm / 1000.0
    return T @ gap


def true_robots(model: str = "ur5"):
    """The simulated rig's robots calibration, exact (zero covariance)."""
    from tmsbot.services.evaluation.evaluate import RobotsCalibration
    from tmsbot.sim.phantom import PHANTOM_BASES, T_FLANGE_HEAD
    from tmsbot.sim.world import T_FLANGE_COIL

    return RobotsCalibration(
        coil_model="ur5",
        phantom_model=model,
        T_flange_coil=T_FLANGE_COIL,
        T_base_phantombase=PHANTOM_BASES[model],
        T_flange_head=T_FLANGE_HEAD,
        T_head_target=target_in_head(),
    )


def demo_options(profile: str, out: Path, duration_s: float, calibration: Path | None, model: str):
    """The demo's options with the phantom rig and its logger in the stack."""
    from tmsbot.services.demo.run import DemoOptions
    from tmsbot.services.ports import free_loopback_host

    host = free_loopback_host()
    return DemoOptions(
        duration_s=duration_s,
        profile=profile,
        out=out,
        calibration_file=calibration,
        seed=UNSEEN_SEED,
        keep_going=True,
        extra_sets={
            "sim": ["head_mover=robot", f"phantom_host={host}", f"phantom_model={model}"],
            "phantom": [f"host={host}", f"model={model}"],
        },
        extra_processes=[
            {
                "name": "phantom",
                "command": ["tmsbot", "run", "phantom"],
                "depends_on": ["router", "sim"],
                # As the chain: a lab's logger has its own PC; here it shares two cores.
                "sched": "fifo",
                "rt_priority": 50,
                "nice": -10,
            }
        ],
    )


def compare(evaluation: dict, report: dict) -> dict:
    """Evaluation against the truth-based report: differences of the RMS figures and whether
    the predicted uncertainty (2 sigma) covers them."""
    coil = evaluation.get("coil_error") or {}
    truth = report.get("coil_error") or {}
    row = {}
    for part, unit, limit in (("position", "mm", AGREE_MM), ("orientation", "deg", AGREE_DEG)):
        ours = (coil.get(part) or {}).get(f"rms_{unit}")
        theirs = (truth.get(part) or {}).get(f"rms_{unit}")
        sigma = ((coil.get("predicted_sigma") or {}).get("all") or {}).get(f"rms_{unit}")
        diff = None if ours is None or theirs is None else round(ours - theirs, 4)
        row[part] = {
            f"evaluate_rms_{unit}": ours,
            f"truth_rms_{unit}": theirs,
            f"difference_{unit}": diff,
            f"predicted_sigma_{unit}": sigma,
            "within_limit": None if diff is None else abs(diff) <= limit,
            "covered_2sigma": None if diff is None or sigma is None else abs(diff) <= 2 * sigma,
        }
    return row


def run(
    out: Path,
    duration_s: float,
    profiles: list[str],
    calibration: Path | None,
    model: str,
    robots: Path | None,
) -> dict:
    from tmsbot.services.demo.run import run_demo
    from tmsbot.services.evaluation import robots_file
    from tmsbot.services.evaluation.judge import judge
    from tmsbot.services.evaluation.recording import read_recording

    out.mkdir(parents=True, exist_ok=True)
    robots_path = out / "robots.json"
    if robots is not None:
        shutil.copy(robots, robots_path)
    else:
        # In a child process: the simulated touches load PyBullet and the simulator (123 MB
        # PSS), which would stay in this process, the demo's supervisor, through every
        # profile (the phantom stack's PSS was 1519-1534 MB against 1500).
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(1) as pool:
            robots_path = pool.apply(calibrate_robots, (out, model))
    cal = robots_file.load(robots_path)
    rows = {}
    for profile in profiles:
        started = time.monotonic()
        run_dir = out / profile
        calibrating = calibration is None
        code = run_demo(demo_options(profile, run_dir, duration_s, calibration, model))
        if calibrating and (run_dir / "calibration.json").exists():
            calibration = out / "calibration.json"  # the first run's, reused by the rest
            shutil.copy(run_dir / "calibration.json", calibration)
        evaluation = judge(read_recording(run_dir / "run.mcap"), cal, _T_base_cam(calibration))
        untracked = any(f["kind"] == "no_tracking" for f in evaluation["findings"])
        if untracked and calibration is not None:
            # A recording can lack its tracking: on a loaded machine the recorder fell behind
            # (the calibration's IR frames above all) and was stopped with its queue unwritten
            # (a fresh-clone run, 2026-12-24: the calibrating run's file held 39 s of
            # calibration, another's 33 s of start-up). Once more, the calibration reused.
            print(f"{profile}: {evaluation.get('refused')}; again with the calibration", flush=True)
            code = run_demo(demo_options(profile, run_dir, duration_s, calibration, model))
            evaluation = judge(read_recording(run_dir / "run.mcap"), cal, _T_base_cam(calibration))
        report = json.loads((run_dir / "report.json").read_text())
        (run_dir / "evaluation.json").write_text(json.dumps(evaluation, indent=1) + "\n")
        rows[profile] = {
            "demo_exit": code,
            "evaluated": evaluation["evaluated"],
            "findings": evaluation["findings"],
            "lag_ms": (evaluation.get("coil_error") or {}).get("lag_ms"),
            "head_error_vs_phantom": {
                k: (evaluation.get("head_error") or {}).get(k) for k in ("position", "orientation")
            },
            "head_error_vs_truth": {
                k: report.get("head_error", {}).get(k) for k in ("position", "orientation")
            },
            "agreement": compare(evaluation, report) if evaluation["evaluated"] else None,
            "minutes": round((time.monotonic() - started) / 60, 1),
        }
        print(json.dumps({profile: rows[profile]["agreement"]}), flush=True)
    result = {
        "what": "issue 33 acceptance test in simulation: evaluate (robots' joint logs + "
        "calibrations) against the truth-based report, per motion profile",
        "duration_s": duration_s,
        "phantom_model": model,
        "random_seed": UNSEEN_SEED,
        "robots": str(robots_path),
        "profiles": rows,
    }
    (out / "acceptance.json").write_text(json.dumps(result, indent=1) + "\n")
    return result


def _T_base_cam(calibration: Path | None) -> np.ndarray | None:
    if calibration is None or not Path(calibration).exists():
        return None
    from tmsbot.schemas import CalibrationResult

    data = json.loads(Path(calibration).read_text())
    return CalibrationResult.model_validate(data["result"]).T_base_cam.to_matrix()


def calibrate_robots(out: Path, model: str) -> Path:
    """Touch data of the simulated rig (sim/phantom_touch.py) solved by ``tmsbot calibrate
    robots``; the robots file's path."""
    from tmsbot.services.evaluation.calibrate import solve_touches
    from tmsbot.services.evaluation.robots_file import save
    from tmsbot.sim.phantom_touch import touch_session

    session = touch_session(model=model, seed=UNSEEN_SEED)
    (out / "touches.json").write_text(json.dumps(session, indent=1) + "\n")
    result = solve_touches(session)
    path = out / "robots.json"
    save(path, result.calibration, {"solve": result.summary()})
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/phantom"))
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--profiles", default=",".join(PROFILES))
    parser.add_argument("--calibration", type=Path, default=None, help="reuse a hand-eye file")
    parser.add_argument("--robots", type=Path, default=None, help="reuse a robots.json")
    parser.add_argument("--model", default="ur5", choices=("ur5", "ur3"))
    args = parser.parse_args(argv)
    result = run(
        args.out, args.duration, args.profiles.split(","), args.calibration, args.model, args.robots
    )
    ok = all(
        r["evaluated"]
        and r["agreement"]
        and all(v["within_limit"] for v in r["agreement"].values())
        for r in result["profiles"].values()
    )
    print(f"acceptance report: {args.out / 'acceptance.json'} ({'agrees' if ok else 'see it'})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
