"""Benchmark: does ``tmsbot evaluate``'s predicted uncertainty cover its difference from the
truth over many robots calibrations, not one? Prints one JSON object.

An acceptance run (``python -m tmsbot.sim.phantom_acceptance``) judges each recording with the
one robots calibration it made (touch seed 33). That calibration's error is a single draw shared
by every profile, so one run says little about how often the predicted 1-sigma covers the
difference. Here every recording of the given acceptance folders is judged again with
calibrations solved from fresh touch sessions of the same simulated rig (seeds never used by
the acceptance test, ``--first-seed`` on), each with its own covariance, exactly as
``tmsbot evaluate`` would (``services/evaluation/evaluate.coil_figures``), and compared with the
truth-based RMS the acceptance run recorded beside it.

Per profile: the difference (evaluate - truth) over the draws (mean, spread), the mean
predicted 1-sigma and its calibration part, and the fraction of draws within 1 and 2 predicted
sigma; pooled: the same fractions over every profile and draw (a normal error: 68 % and 95 %).

Run: ``python tests/bench/phantom_coverage.py --acceptance out/phantom [--acceptance ...]
[--draws 30] [--first-seed 100]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def profiles(folder: Path):
    """(name, recording, truth RMS (mm, deg), phantom model) of each evaluated profile."""
    acceptance = json.loads((folder / "acceptance.json").read_text())
    for name, p in acceptance["profiles"].items():
        agreement = p.get("agreement")
        run = folder / name / "run.mcap"
        if not p.get("evaluated") or agreement is None or not run.exists():
            continue
        truth = (agreement["position"]["truth_rms_mm"], agreement["orientation"]["truth_rms_deg"])
        yield f"{name} ({folder.name})", run, truth, acceptance.get("phantom_model", "ur5")


def judged(run: Path, calibrations) -> list[dict]:
    """``coil_figures`` of one recording under each calibration."""
    from tmsbot.services.evaluation.evaluate import JointLog, coil_figures
    from tmsbot.services.evaluation.recording import arrays, read_recording

    logs = read_recording(run)
    a = arrays(logs)
    phantom = JointLog(a["phantom_t"], a["phantom_q"])
    coil = JointLog(a["coil_t"], a["coil_q"])
    return [coil_figures(phantom, coil, cal, logs.window_ns) for cal in calibrations]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--acceptance", type=Path, action="append", required=True)
    ap.add_argument("--draws", type=int, default=30)
    ap.add_argument("--first-seed", type=int, default=100)
    a = ap.parse_args(argv)
    from tmsbot.services.evaluation.calibrate import solve_touches
    from tmsbot.sim.phantom_touch import touch_session

    seeds = list(range(a.first_seed, a.first_seed + a.draws))
    cals: dict[str, list] = {}
    rows, z_all = {}, []
    for folder in a.acceptance:
        for name, run, truth, model in profiles(folder):
            if model not in cals:
                cals[model] = [
                    solve_touches(touch_session(model=model, seed=s)).calibration for s in seeds
                ]
            figures = judged(run, cals[model])
            row = {}
            for i, (what, unit) in enumerate((("position", "mm"), ("orientation", "deg"))):
                diff = np.array([f[what][f"rms_{unit}"] - truth[i] for f in figures])
                sigma = np.array([f["predicted_sigma"]["all"][f"rms_{unit}"] for f in figures])
                cal_part = np.array(
                    [f["predicted_sigma"]["all"]["from_calibration_mm_deg"][i] for f in figures]
                )
                z = np.abs(diff) / sigma
                z_all += z.tolist()
                row[what] = {
                    f"difference_{unit}_mean": round(float(diff.mean()), 4),
                    f"difference_{unit}_std": round(float(diff.std(ddof=1)), 4),
                    f"difference_{unit}_max_abs": round(float(np.abs(diff).max()), 4),
                    f"predicted_sigma_{unit}_mean": round(float(sigma.mean()), 4),
                    f"from_calibration_{unit}_mean": round(float(cal_part.mean()), 4),
                    "within_1_sigma": round(float((z <= 1.0).mean()), 3),
                    "within_2_sigma": round(float((z <= 2.0).mean()), 3),
                }
            rows[name] = row
    z_all = np.asarray(z_all)
    out = {
        "draws": a.draws,
        "seeds": [seeds[0], seeds[-1]],
        "profiles": rows,
        "pooled": {
            "figures": int(z_all.size),
            "within_1_sigma": round(float((z_all <= 1.0).mean()), 3),
            "within_2_sigma": round(float((z_all <= 2.0).mean()), 3),
            "within_3_sigma": round(float((z_all <= 3.0).mean()), 3),
        },
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
