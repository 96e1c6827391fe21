"""The report's navigation section: the registration's real error at the planned target and
the coil's against the plan, scored against the simulator's truth (``tmsbot demo --mri``).

It reads only what a consumer would have admitted, taken from the report's one pass over the
recording (``report_file(..., on_admitted=NavigationCollector.passing)``: the bus's own
admission with the recording's liveliness tokens), like the rest of the report: a forged
registration or truth from a second session never enters these figures.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np

#: The topics (after ``tmsbot/<rig>/``) this section reads.
TOPICS = (
    "navigator/registration",
    "navigator/error",
    "navigator/plan",
    "head_tracker/pose",
    "motion_compensator/goal",
    "sim/truth/state",
)


class NavigationCollector:
    """Keeps, from the report's admitted messages as they pass (``collect``'s ``on_admitted``),
    the ``(key expression, payload)`` of those on :data:`TOPICS`, in their order (``taken``)."""

    def __init__(self, topics: Iterable[str] = TOPICS) -> None:
        self._wanted = tuple("/" + t for t in topics)
        self.taken: list[tuple[str, bytes]] = []

    def passing(self, key_expr: str, log_time_ns: int, payload: bytes) -> None:
        """Look at one admitted ``(key, log_time_ns, payload)``; keep it if it is wanted."""
        if key_expr.endswith(self._wanted):
            self.taken.append((key_expr, payload))


def _pose(d: dict) -> np.ndarray:
    from tmsbot.schemas import Pose

    return Pose.model_validate(d).to_matrix()


def navigation_report(
    messages: Iterable[tuple[str, bytes]], truth: Path | None, depth_mm: float = 20.0
) -> dict:
    """The navigation section of the report, from the recording's admitted messages on
    :data:`TOPICS` (:attr:`NavigationCollector.taken`) and the simulator's truth.

    - ``registration``: the accepted registration's figures (predicted TRE, RMS, fit time,
      time from the first tracked head pose of its reference to the acceptance).
    - ``tre_mm``: the real error at the cortical target of ``T_head_mri`` through each tracked
      head pose (``T_cam_head @ T_head_mri``) against the truth's (``T_cam_head_true @
      T_head_mri_true``), RMS and max over the tracking phase and at the registration's
      frame (the registration's error and the tracker's of that frame); the registration's
      alone (against the truth averaged over its cloud's frames); the predicted TRE over each.
    - ``coil_to_plan``: the simulator's coil error against the planned target while the
      compensator tracked (RMS, max; mm and deg).
    - ``live_error``: the navigator's own error at the target and on-target share.
    """
    from tmsbot.schemas.geometry import invert

    regs, poses, truths, goals, errors, plan = [], {}, [], [], [], None
    for key, payload in messages:
        topic = key.split("/", 2)[-1]
        if topic == "navigator/registration":
            regs.append(json.loads(payload))
        elif topic == "head_tracker/pose":
            d = json.loads(payload)
            if d.get("state") == "TRACKING" and d.get("T_cam_head"):
                poses[d["header"]["stamp_ns"]] = d
        elif topic == "sim/truth/state":
            truths.append(json.loads(payload))
        elif topic == "motion_compensator/goal":
            d = json.loads(payload)
            goals.append((d["header"]["stamp_ns"], d["mode"]))
        elif topic == "navigator/error":
            errors.append(json.loads(payload))
        elif topic == "navigator/plan" and plan is None:
            plan = json.loads(payload)
    accepted = [r for r in regs if r["state"] == "accepted"]
    out: dict = {
        "registrations": {s: sum(r["state"] == s for r in regs) for s in ("accepted", "refused",
                                                                            "slipped")},
    }  # fmt: skip
    if not accepted:
        out["missing"] = "no registration accepted"
        return out
    reg = accepted[-1]
    ref = reg["reference_stamp_ns"]
    first_tracked = min((s for s, p in poses.items() if p["reference_stamp_ns"] == ref),
                        default=None)  # fmt: skip
    out["registration"] = {
        "predicted_tre_target_mm": round(reg["predicted_tre_target_mm"], 3),
        "predicted_tre_coil_mm": round(reg["predicted_tre_coil_mm"], 3),
        "surface_rms_mm": round(reg["surface_rms_mm"], 3),
        "inlier_fraction": round(reg["inlier_fraction"], 3),
        "fit_s": round(reg["duration_s"], 2),
        "frames": reg["frames"],
        "tracked_to_accepted_s": (
            round((reg["header"]["stamp_ns"] - first_tracked) / 1e9, 2) if first_tracked else None
        ),
    }
    track = sorted(s for s, mode in goals if mode == "track")
    if truth is None:
        out["tre_mm"] = "no truth for this MRI (truth_<head>.json)"
    else:
        from tmsbot.services.common.simulator import simulator_attr

        T_htrue_mri = simulator_attr("mri_example", "load_truth")(truth)
        T_htrack_mri = _pose(reg["T_head_mri"])
        if plan is not None:  # the plan's own cortical point (RAS mm)
            q = np.append(1e-3 * np.asarray(plan["targets"][plan["active"]]["cortex_mm"]), 1.0)
        else:
            M_c = _pose(reg["T_mri_coil"])  # the planned coil (C) in MRI metres
            q = np.append(M_c[:3, 3] + 1e-3 * depth_mm * M_c[:3, 2], 1.0)  # C's z: inward
        by_stamp = {t["header"]["stamp_ns"]: t for t in truths}

        def tre_at(stamp: int) -> float | None:
            p, t = poses.get(stamp), by_stamp.get(stamp)
            if p is None or t is None or p["reference_stamp_ns"] != ref:
                return None
            a = _pose(p["T_cam_head"]) @ T_htrack_mri @ q
            b = _pose(t["T_cam_head"]) @ T_htrue_mri @ q
            return 1e3 * float(np.linalg.norm((a - b)[:3]))

        at_reg = tre_at(reg["cloud_stamp_ns"])
        # The registration alone: against where the target truly was in H over the frames of
        # its cloud (their mean: the cloud was averaged over them, and so is the tracker's
        # frame-to-frame error, which a single frame's TRE above carries).
        before = [s for s in poses if s <= reg["cloud_stamp_ns"]]
        cloud_frames = sorted(s for s in before if poses[s]["reference_stamp_ns"] == ref)
        cloud_frames = cloud_frames[-reg["frames"] :]
        truths_h = [
            invert(_pose(poses[s]["T_cam_head"])) @ _pose(by_stamp[s]["T_cam_head"])
            @ T_htrue_mri @ q
            for s in cloud_frames if s in by_stamp
        ]  # fmt: skip
        reg_only = (
            1e3 * float(np.linalg.norm((T_htrack_mri @ q - np.mean(truths_h, axis=0))[:3]))
            if truths_h
            else None
        )
        window = [s for s in poses if track and track[0] <= s <= track[-1]]
        during = [x for x in (tre_at(s) for s in window) if x is not None]
        rms = float(np.sqrt(np.mean(np.square(during)))) if during else None
        out["tre_mm"] = {
            "registration_only": None if reg_only is None else round(reg_only, 3),
            "predicted_over_registration_only": (
                round(reg["predicted_tre_target_mm"] / reg_only, 3) if reg_only else None
            ),
            "at_registration": None if at_reg is None else round(at_reg, 3),
            "tracking_rms": None if rms is None else round(rms, 3),
            "tracking_max": round(max(during), 3) if during else None,
            "n": len(during),
            "predicted_over_measured": (
                round(reg["predicted_tre_target_mm"] / rms, 3) if rms else None
            ),
        }
    if track:
        on = [t for t in truths if track[0] <= t["header"]["stamp_ns"] <= track[-1]
              and t.get("coil_error_mm") is not None]  # fmt: skip
        mm = np.array([t["coil_error_mm"] for t in on])
        deg = np.array([t["coil_error_deg"] for t in on])
        out["coil_to_plan"] = (
            {
                "rms_mm": round(float(np.sqrt(np.mean(mm**2))), 3),
                "max_mm": round(float(mm.max()), 3),
                "rms_deg": round(float(np.sqrt(np.mean(deg**2))), 3),
                "max_deg": round(float(deg.max()), 3),
                "n": len(mm),
                "against": "the simulator's target at the plan"
                if truth is not None
                else "the simulator's own target (no truth: not the plan)",
            }
            if len(mm)
            else "no truth while tracking"
        )
        live = [e for e in errors if track[0] <= e["header"]["stamp_ns"] <= track[-1]]
        if live:
            t_mm = np.array([e["target_error_mm"] for e in live])
            out["live_error"] = {
                "target_error_rms_mm": round(float(np.sqrt(np.mean(t_mm**2))), 3),
                "on_target_share": round(float(np.mean([e["on_target"] for e in live])), 3),
                "n": len(live),
            }
    return out
