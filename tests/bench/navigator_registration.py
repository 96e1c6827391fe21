"""Markerless MRI-face registration on every library head: TRE measured at a cortical target
20 mm below the scalp (C3) against the TRE the fit predicts, and the time it takes.

The MRI is each head's synthetic T1 (sim.mri_phantom, 2 mm voxels, oblique, radiological);
the camera cloud is the same head seen by the simulated Kinect v2 at 1.15 m (nominal noise,
hair 3-10 mm over the scalp with IR holes, the mean of 10 frames of a still head,
depth-corrected as the camera service does); the truth is the phantom's T_head_mri. Timed:
``register_face`` alone (coarse start without a human + robust ICP + covariance). Prints one
JSON object.

    python tests/bench/navigator_registration.py [--seeds 3] [--frames 10]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from navigator_scene import make_case  # noqa: E402

from tmsbot.services.navigator.registration import check_registration, register_face  # noqa: E402
from tmsbot.services.navigator.registration_types import RegistrationRefusedError  # noqa: E402
from tmsbot.sim.head_library import HEAD_NAMES  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--heads", nargs="*", default=list(HEAD_NAMES))
    args = ap.parse_args()
    rows = []
    for name in args.heads:
        for seed in range(args.seeds):
            case = make_case(name, seed=100 + seed, frames=args.frames)
            t0 = time.perf_counter()
            reg = register_face(case.scalp, case.cloud_m)
            elapsed = time.perf_counter() - t0
            try:
                check_registration(reg, case.target_mri_mm, 2.0, None, case.T_cam_mri[:3, :3])
                verdict = "accepted"
            except RegistrationRefusedError as exc:
                verdict = f"refused: {exc}"
            # The coil on the plan through the chain the compensator will use: the C3 target
            # 4 mm out (matsimnibs), T_cam_coil = T_cam_mri @ T_mri_coil_m, against the truth.
            plan = case.plan_matsimnibs()
            coil_err_mm, coil_err_deg = case.coil_error(reg.T_frame_mri, plan)
            rows.append(
                {
                    "head": name,
                    "coil_centre_error_mm": round(coil_err_mm, 3),
                    "coil_angle_error_deg": round(coil_err_deg, 3),
                    "seed": 100 + seed,
                    "tre_mm": round(case.tre_mm(reg.T_frame_mri), 3),
                    "predicted_tre_mm": round(
                        float(reg.predicted_tre_mm(case.target_mri_mm)[0]), 3
                    ),
                    "surface_rms_mm": round(reg.surface_rms_mm, 3),
                    "inlier_fraction": round(reg.inlier_fraction, 3),
                    "seconds": round(elapsed, 2),
                    "verdict": verdict,
                }
            )
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    tre = np.array([r["tre_mm"] for r in rows])
    pred = np.array([r["predicted_tre_mm"] for r in rows])
    secs = np.array([r["seconds"] for r in rows])
    coil_mm = np.array([r["coil_centre_error_mm"] for r in rows])
    coil_deg = np.array([r["coil_angle_error_deg"] for r in rows])
    per_head = {}
    for name in args.heads:
        t = np.array([r["tre_mm"] for r in rows if r["head"] == name])
        p = np.array([r["predicted_tre_mm"] for r in rows if r["head"] == name])
        rms_t, rms_p = float(np.sqrt(np.mean(t**2))), float(np.sqrt(np.mean(p**2)))
        per_head[name] = {
            "tre_rms_mm": round(rms_t, 3),
            "tre_max_mm": round(float(t.max()), 3),
            "predicted_rms_mm": round(rms_p, 3),
            "predicted_over_measured": round(rms_p / rms_t, 2),
        }
    rms_t, rms_p = float(np.sqrt(np.mean(tre**2))), float(np.sqrt(np.mean(pred**2)))
    print(
        json.dumps(
            {
                "bench": "navigator_registration",
                "cases": len(rows),
                "frames_averaged": args.frames,
                "tre_rms_mm": round(rms_t, 3),
                "tre_max_mm": round(float(tre.max()), 3),
                "predicted_rms_mm": round(rms_p, 3),
                "predicted_over_measured": round(rms_p / rms_t, 2),
                "coil_centre_error_rms_mm": round(float(np.sqrt(np.mean(coil_mm**2))), 3),
                "coil_angle_error_rms_deg": round(float(np.sqrt(np.mean(coil_deg**2))), 3),
                "seconds_p50": round(float(np.median(secs)), 2),
                "seconds_max": round(float(secs.max()), 2),
                "accepted": sum(r["verdict"] == "accepted" for r in rows),
                "per_head": per_head,
                "rows": rows,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
