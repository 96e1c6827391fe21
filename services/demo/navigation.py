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

#: The shipped example plan (sim/mri_example.py wrote it for the 'average' head).
DATA = Path(__file__).resolve().parents[1] / "navigator" / "data"


#: The anchors' targets for the navigation section (issue 29).
NAV_TARGETS = {
    "tre_rms_mm": 2.0,
    "coil_rms_mm": 1.5,
    "coil_rms_deg": 2.0,
    "predicted_ratio": 1.5,
    "registration_s": 10.0,
}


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


def report_navigation(report: dict, options, messages: list[tuple[str, bytes]]) -> list[str]:
    """Add the navigation section to ``report`` and print it; the names of missed targets.
    ``messages``: the report's admitted ones on the section's topics (``NavigationCollector``)."""
    plan = plan_files(options.mri, options.target, options.extra_sets, options.out)
    from tmsbot.services.recorder.navigation_report import navigation_report

    nav = navigation_report(messages, plan.truth)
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
