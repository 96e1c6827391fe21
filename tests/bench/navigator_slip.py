"""Slip detection of the head reference: false events on a still head and the delay to flag a
3 mm re-initialisation of the tracker's head frame, on library heads.

Per head: the registration in use from one 10-frame view; then ``--still`` re-fits on fresh
views of the still head (each a new noise field: harsher than a real camera, whose field
drifts over 2-5 s) and ``--slipped`` re-fits with the cloud shifted 3 mm; re-fits every
0.45 s (10 frames + ICP). ``register_face(..., T_init=in_use)`` timed as the re-fit. Prints
one JSON object.

    python tests/bench/navigator_slip.py [--still 10] [--slipped 6]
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

from tmsbot.schemas.geometry import make_transform  # noqa: E402
from tmsbot.services.navigator.registration import register_face  # noqa: E402
from tmsbot.services.navigator.slip import SlipMonitor  # noqa: E402
from tmsbot.sim.head_library import HEAD_NAMES  # noqa: E402

PERIOD_S = 0.45


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--still", type=int, default=10)
    ap.add_argument("--slipped", type=int, default=6)
    ap.add_argument("--heads", nargs="*", default=list(HEAD_NAMES))
    args = ap.parse_args()
    rows, refit_s = [], []
    for h, name in enumerate(args.heads):
        base = 1000 * (h + 1)
        case = make_case(name, seed=base)
        reg = register_face(case.scalp, case.cloud_m)
        tre = float(reg.predicted_tre_mm(case.target_mri_mm)[0])
        mon = SlipMonitor(reg.T_frame_mri, tre, case.target_mri_mm)
        stamp, false_events = 0, 0
        off = make_transform(np.eye(3), np.array([1.0, -1.0, 0.5]) / 1.5 * 3e-3)
        detected_s = None
        for k in range(args.still + args.slipped):
            view = make_case(name, seed=base + 1 + k)
            cloud = view.cloud_m if k < args.still else view.cloud_m @ off[:3, :3].T + off[:3, 3]
            t0 = time.perf_counter()
            refit = register_face(case.scalp, cloud, T_init=reg.T_frame_mri)
            refit_s.append(time.perf_counter() - t0)
            stamp += int(PERIOD_S * 1e9)
            event = mon.update(
                refit.T_frame_mri, refit.predicted_tre_mm(case.target_mri_mm)[0], stamp
            )
            if event is not None and k < args.still:
                false_events += 1
                mon.accept(reg.T_frame_mri, tre)
            elif event is not None and detected_s is None:
                detected_s = (k - args.still + 1) * PERIOD_S
        rows.append(
            {
                "head": name,
                "false_events": false_events,
                "still_refits": args.still,
                "slip_detected_after_s": detected_s,
                "limit_mm": round(mon.limit_mm(), 2),
            }
        )
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    detected = [r["slip_detected_after_s"] for r in rows]
    print(
        json.dumps(
            {
                "bench": "navigator_slip",
                "false_events": sum(r["false_events"] for r in rows),
                "still_refits": args.still * len(rows),
                "slips_detected": sum(d is not None for d in detected),
                "slips": len(rows),
                "detected_after_s_max": max((d for d in detected if d is not None), default=None),
                "refit_seconds_p50": round(float(np.median(refit_s)), 3),
                "refit_seconds_max": round(float(np.max(refit_s)), 3),
                "rows": rows,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
