"""``tmsbot demo --mri FILE --target FILE``: the demo on a planned target (the navigator).

The plan's files (defaults: the shipped example, ``services/navigator/data/``, made from the
simulator's ``average`` head; for another ``--set sim.head=NAME`` the same example is made for
that head in the run's folder), the settings that put the navigator in the stack and the
compensator on the plan, the operator's stage that waits for the registration instead of
teaching, and the report's navigation section scored against the simulator's truth.

The simulator's head is the MRI's: the same library head, with hair the MRI does not see, and
the MRI's pose in it (``truth_<head>.json``: ``T_head_mri``), so the registration's real
error and the coil's error against the plan are known.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The shipped example plan (sim/mri_example.py wrote it for the 'average' head).
DATA = Path(__file__).resolve().parents[1] / "navigator" / "data"


@dataclass(frozen=True)
class PlanFiles:
    """The plan's head model, its target file and the simulator's truth (None: unknown)."""

    mri: Path
    target: Path
    truth: Path | None


def _sim_head(extra_sets: dict[str, list[str]]) -> tuple[str, int]:
    head, seed = "average", 0
    for item in extra_sets.get("sim", []):
        name, _, value = item.partition("=")
        if name == "head" and value != "default":
            head = value
        elif name == "head_seed":
            seed = int(value)
    return head, seed


def plan_files(
    mri: Path | str | None, target: Path | None, extra_sets: dict[str, list[str]], out: Path
) -> PlanFiles:
    """The plan to run: the files given, else (``mri`` None or ``"example"``) the example of
    the simulator's head (shipped for ``average``, made in ``out/plan`` for another library
    head).

    A given MRI's truth is the ``truth_*.json`` beside it that names it (sim/mri_example.py's
    layout), else none: the run then reports no real TRE.

    Raises
    ------
    ValueError
        Only one of the two files given, or a file missing.
    """
    if mri is not None and str(mri) == "example":
        mri = None
    if (mri is None) != (target is None):
        raise ValueError("--mri and --target go together (or neither: the example plan)")
    if mri is None:
        head, seed = _sim_head(extra_sets)
        shipped = DATA / f"t1_{head}.nii.gz"
        if seed == 0 and shipped.is_file():
            return PlanFiles(shipped, DATA / f"target_{head}_c3.json", DATA / f"truth_{head}.json")
        made = PlanFiles(out / "plan" / f"t1_{head}.nii.gz", out / "plan" /
                         f"target_{head}_c3.json", out / "plan" / f"truth_{head}.json")  # fmt: skip
        if not all(p.is_file() for p in (made.mri, made.target, made.truth)):
            from tmsbot.services.common.simulator import simulator_attr

            # The simulator's head made into an MRI (looked up by name: no sim import).
            simulator_attr("mri_example", "write_example")(out / "plan", head, seed)
        return made
    for path in (mri, target):
        if not Path(path).is_file():
            raise ValueError(f"{path} does not exist")
    truth = None
    for candidate in Path(mri).parent.glob("truth_*.json"):
        stem = candidate.stem.removeprefix("truth_")
        if Path(mri).name.startswith(f"t1_{stem}."):
            truth = candidate
    return PlanFiles(Path(mri), Path(target), truth)


def cortex_depth_mm(files: PlanFiles) -> float:
    """Depth (mm) of the cortical target below the coil centre: the example's (20 mm below
    the scalp, ``truth_*.json``), else the navigator's default (20 mm below the coil)."""
    if files.truth is not None:
        depth = json.loads(Path(files.truth).read_text()).get("cortex_depth_below_coil_mm")
        if depth is not None:
            return float(depth)
    return 20.0


def navigation_sets(files: PlanFiles) -> dict[str, list[str]]:
    """``--set`` items per service: the navigator's plan, the compensator on it, the
    simulator's hair and (with a truth) its target at the plan."""
    sets = {
        "navigator": [
            f"head_model={files.mri}",
            f"target_file={files.target}",
            f"tre_depth_mm={cortex_depth_mm(files)}",
        ],
        "motion-compensator": ["target_source=navigator"],
        "sim": ["hair=true"],
    }
    if files.truth is not None:
        sets["sim"] += [f"target_file={files.target}", f"mri_truth_file={files.truth}"]
    return sets


async def wait_for_registration(bus, progress, timeout_s: float = 120.0):
    """The operator's stage on a plan: wait until the navigator accepts a registration (each
    refusal said, with its reason); the accepted message. Raises StageError on timeout:
    nothing has moved."""
    from tmsbot.schemas.navigation import NavigationRegistration
    from tmsbot.services.demo.operator import StageError

    regs = bus.subscribe("navigator/registration", NavigationRegistration, latest=False)
    started = time.monotonic()
    last_reason = "no registration yet"
    said: set[tuple[str, str]] = set()
    while (left := timeout_s - (time.monotonic() - started)) > 0:
        try:
            reg = await regs.get(timeout=left)
        except TimeoutError:
            break
        if (reg.state, reg.reason) not in said and reg.state != "accepted":
            said.add((reg.state, reg.reason))
            progress(f"registration {reg.state}: {reg.reason or '-'}")
        if reg.state == "accepted":
            progress(
                f"registered the MRI without a human in {time.monotonic() - started:.1f} s "
                f"(fit {reg.duration_s:.1f} s, {reg.frames} frames): face RMS "
                f"{reg.surface_rms_mm:.2f} mm, predicted TRE {reg.predicted_tre_target_mm:.2f} "
                f"mm at the target, {reg.predicted_tre_coil_mm:.2f} mm at the coil centre"
            )
            regs.close()
            return reg
        last_reason = reg.reason or reg.state
    regs.close()
    raise StageError(
        f"no registration accepted within {timeout_s:.0f} s ({last_reason}): no target, "
        "nothing moved"
    )


def _pose(d: dict) -> np.ndarray:
    from tmsbot.schemas import Pose

    return Pose.model_validate(d).to_matrix()


def navigation_report(recording: Path, truth: Path | None, depth_mm: float = 20.0) -> dict:
    """The navigation section of the report, from the recording and the simulator's truth.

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
    from tmsbot.services.recorder.reader import read_messages

    regs, poses, truths, goals, errors, plan = [], {}, [], [], [], None
    for m in read_messages(recording):
        topic = m.key.split("/", 2)[-1]
        if topic == "navigator/registration":
            regs.append(json.loads(m.payload))
        elif topic == "head_tracker/pose":
            d = json.loads(m.payload)
            if d.get("state") == "TRACKING" and d.get("T_cam_head"):
                poses[d["header"]["stamp_ns"]] = d
        elif topic == "sim/truth/state":
            truths.append(json.loads(m.payload))
        elif topic == "motion_compensator/goal":
            d = json.loads(m.payload)
            goals.append((d["header"]["stamp_ns"], d["mode"]))
        elif topic == "navigator/error":
            errors.append(json.loads(m.payload))
        elif topic == "navigator/plan" and plan is None:
            plan = json.loads(m.payload)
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


#: The anchors' targets for the navigation section (issue 29).
NAV_TARGETS = {
    "tre_rms_mm": 2.0,
    "coil_rms_mm": 1.5,
    "coil_rms_deg": 2.0,
    "predicted_ratio": 1.5,
    "registration_s": 10.0,
}


def navigation_summary(nav: dict) -> list[str]:
    """Lines for the demo's summary: each figure beside its target, and what missed."""
    lines, missed = [], []

    def row(name, value, target, unit, ok):
        lines.append(f"{name:<34} {value:<12} target {target}{unit}")
        if not ok:
            missed.append(name)

    reg = nav.get("registration")
    if reg is None:
        return [f"navigation: {nav.get('missing', 'no registration')}"], ["registration"]
    took = reg["tracked_to_accepted_s"]
    row("registration (head tracked -> ok)", f"{took} s", "<= 10", " s",
        took is not None and took <= NAV_TARGETS["registration_s"])  # fmt: skip
    tre = nav.get("tre_mm")
    if isinstance(tre, dict) and tre["tracking_rms"] is not None:
        row("TRE at the target, RMS", f"{tre['tracking_rms']:.2f} mm", "<= 2.0", " mm",
            tre["tracking_rms"] <= NAV_TARGETS["tre_rms_mm"])  # fmt: skip
        # One registration is one draw of its error: the ratio is judged over runs (the
        # bench's 40 views), so here it is shown, not checked.
        ratio = tre["predicted_over_registration_only"]
        row("predicted TRE / registration's", f"{ratio:.2f}" if ratio else "n/a",
            "1/1.5 .. 1.5 over runs", "", True)  # fmt: skip
    coil = nav.get("coil_to_plan")
    if isinstance(coil, dict):
        row("coil to plan while tracking, RMS", f"{coil['rms_mm']:.2f} mm", "<= 1.5", " mm",
            coil["rms_mm"] <= NAV_TARGETS["coil_rms_mm"])  # fmt: skip
        row("coil to plan while tracking, RMS", f"{coil['rms_deg']:.2f} deg", "<= 2", " deg",
            coil["rms_deg"] <= NAV_TARGETS["coil_rms_deg"])  # fmt: skip
    return lines, missed


def navigator_process(after: list[str]):
    """The navigator's process for the demo's stack: in the ordinary class at nice 5 (its fits
    and re-fits must not take the chain's CPU), after the head tracker."""
    from tmsbot.services.supervisor.stack import ProcessSpec

    return ProcessSpec(
        name="navigator", command=["tmsbot", "run", "navigator"], nice=5, depends_on=after
    )


def report_navigation(report: dict, options, recording: Path) -> list[str]:
    """Add the navigation section to ``report`` and print it; the names of missed targets."""
    plan = plan_files(options.mri, options.target, options.extra_sets, options.out)
    nav = navigation_report(recording, plan.truth)
    nav["plan"] = {"mri": str(plan.mri), "target": str(plan.target), "truth": str(plan.truth)}
    report["navigation"] = nav
    lines, missed = navigation_summary(nav)
    print("navigation (against the simulator's truth):")
    for line in lines:
        print("  " + line)
    if missed:
        print("navigation targets NOT met: " + ", ".join(missed))
    return [_Missed(name) for name in missed]


@dataclass(frozen=True)
class _Missed:
    """A missed navigation target, as the demo's summary lists them (``describe``)."""

    name: str

    def describe(self) -> str:
        return f"navigation: {self.name}"
