"""The navigator's demo on several library heads, one after another: ``tmsbot demo --mri
example`` (each head's own example plan, its MRI registered without a human, the coil on the
plan) at nominal noise with the camera's depth correction; one JSON object with each run's
figures against the simulator's truth and the runs pooled.

    python tests/bench/navigator_demo.py --calibration CAL.json --depth-correction CORR.json
        [--heads average small_round long_narrow] [--duration 30] [--out out/bench_nav]

``CAL.json``: a hand-eye calibration of the simulated rig at nominal noise (a demo's
``calibration.json``); ``CORR.json``: ``tmsbot calibrate depth-sim CORR.json --noise nominal``.
Pooled: the RMS of the registrations' real errors (each against the truth averaged over its
cloud's frames) beside the RMS of their predictions, so the prediction is judged over runs,
not on one draw. Each run also records the machine's load (other work slows a run's stack).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np


def run_one(head: str, args) -> dict:
    out = args.out / head
    cmd = [
        sys.executable, "-m", "tmsbot.services.cli", "demo", "--mri", "example",
        "--duration", str(args.duration), "--open", "--keep-going", "--out", str(out),
        "--calibration", str(args.calibration), "--set", "sim.noise=nominal",
        "--set", f"camera.depth_correction_file={args.depth_correction}",
        "--set", f"sim.head={head}", "--seed", str(args.seed),
    ]  # fmt: skip
    load_before = os.getloadavg()[0]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    row = {"head": head, "exit": done.returncode, "load_1min": [round(load_before, 1)]}
    row["load_1min"].append(round(os.getloadavg()[0], 1))
    try:
        report = json.loads((out / "report.json").read_text())
    except FileNotFoundError:
        return row | {"failure": done.stderr[-500:]}
    nav = report.get("navigation", {})
    coil = report.get("coil_error") or {}
    head_err = report.get("head_error") or {}
    return row | {
        "registration": nav.get("registration"),
        "tre_mm": nav.get("tre_mm"),
        "coil_to_plan": nav.get("coil_to_plan"),
        "live_error": nav.get("live_error"),
        "coil_error": {k: coil.get(k) for k in ("position", "orientation")},
        "head_error": {k: head_err.get(k) for k in ("position", "orientation")},
        "safety": ((report.get("safety") or {}).get("by_kind")),
    }


def pooled(rows: list[dict]) -> dict:
    real, pred = [], []
    for r in rows:
        tre = r.get("tre_mm") or {}
        if isinstance(tre, dict) and tre.get("registration_only") is not None:
            real.append(tre["registration_only"])
            pred.append(r["registration"]["predicted_tre_target_mm"])
    if not real:
        return {}
    rms_real = float(np.sqrt(np.mean(np.square(real))))
    rms_pred = float(np.sqrt(np.mean(np.square(pred))))
    return {
        "registrations": len(real),
        "real_rms_mm": round(rms_real, 3),
        "predicted_rms_mm": round(rms_pred, 3),
        "predicted_over_real": round(rms_pred / rms_real, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calibration", type=Path, required=True)
    parser.add_argument("--depth-correction", type=Path, required=True)
    parser.add_argument("--heads", nargs="+", default=["average", "small_round", "long_narrow"])
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("out/bench_nav"))
    args = parser.parse_args()
    rows = [run_one(head, args) for head in args.heads]
    print(json.dumps({"runs": rows, "pooled": pooled(rows)}, indent=1))


if __name__ == "__main__":
    main()
