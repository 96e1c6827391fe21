"""Robot-to-robot calibration recovery on simulated touch sessions: prints one JSON object.

``python tests/bench/phantom_calibration.py [--seeds 5] [--touch-mm 0.1] [--poses 12]``:
per seed, the error of T_base_phantombase (at its origin) and T_flange_head against the
simulated rig's, the residual RMS and the predicted 1-sigma (services/evaluation/calibrate.py on
sim/phantom_touch.py's sessions).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from tmsbot.schemas.geometry import pose_error
from tmsbot.services.evaluation.calibrate import solve_touches
from tmsbot.sim.phantom_touch import touch_session


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--touch-mm", type=float, default=0.1)
    parser.add_argument("--poses", type=int, default=12)
    args = parser.parse_args()
    rows = []
    for seed in range(1, args.seeds + 1):
        s = touch_session(seed=seed, n_poses=args.poses, touch_mm=args.touch_mm)
        sol = solve_touches(s)
        row = {"seed": seed, **sol.summary()}
        for name, est in (
            ("T_base_phantombase", sol.calibration.T_base_phantombase),
            ("T_flange_head", sol.calibration.T_flange_head),
        ):
            d_m, a_rad = pose_error(est, np.asarray(s["truth"][name]))
            row[f"{name}_error_mm_deg"] = [round(d_m * 1e3, 4), round(float(np.degrees(a_rad)), 4)]
        rows.append(row)
    worst = {
        k: np.max([r[k] for r in rows], axis=0).round(4).tolist()
        for k in ("T_base_phantombase_error_mm_deg", "T_flange_head_error_mm_deg")
    }
    print(
        json.dumps({"touch_mm": args.touch_mm, "poses": args.poses, "worst": worst, "runs": rows})
    )


if __name__ == "__main__":
    main()
