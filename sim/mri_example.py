"""The example plan of the simulator's heads: a small synthetic T1 NIfTI of a head-library head
and a SimNIBS ``matsimnibs`` target at C3 (the coil 5 mm out, or further where a rim would come
nearer the scalp than 4 mm; its cortical point 20 mm below the scalp), with the truth the
simulator needs (``T_head_mri``).

``python -m tmsbot.sim.mri_example OUT_DIR [--head NAME]`` writes ``t1_<head>.nii.gz``,
``target_<head>_c3.json`` and ``truth_<head>.json``. The shipped example
(``services/navigator/data/``) is this for the ``average`` head; ``tmsbot demo --mri`` makes
the others on the fly for ``--set sim.head=NAME``.

The target's axes are the simulator's own C3 coil target (``HeadShape.scalp_target``, the
project's coil frame C) turned into SimNIBS's (``targets.R_SIMNIBS_C``), so the planned coil
is the pose the simulator's taught demo reaches, and ``T_mri_c_m(plan)`` gives it back.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tmsbot.schemas.geometry import invert
from tmsbot.sim.mri_phantom import head_in_mri_mm, t1_phantom

#: The example's T1: 2 mm voxels and no noise keep it ~160 kB gzipped (3 % noise: 2.2 MB).
VOXEL_MM = 2.0
NOISE = 0.0
#: The coil centre out from the scalp, mm: hair and casing (SimNIBS's default is 4 mm), as
#: the simulator's taught target keeps 5 mm (``SimSettings.target_gap_mm``). At 4 mm the
#: coil's rim touched a long, narrow head's scalp as tracking began (a nominal-noise demo).
OFFSET_MM = 5.0
#: The coil's face and rims at least this far from the scalp (mm): the centre goes further
#: out than OFFSET_MM where the head's curvature brings a rim nearer (the long_narrow head's
#: C3: a rim 1.6 mm off at 5 mm, and it touched; services/navigator/clearance.py).
MIN_CLEARANCE_MM = 4.0
#: The cortical target's depth below the scalp, mm (below the coil centre: + the offset).
DEPTH_MM = 20.0


def example_target(head, T_head_mri: np.ndarray, site: str = "c3") -> np.ndarray:
    """(4, 4) the ``matsimnibs`` (RAS mm, SimNIBS axes) of the simulator's coil target at
    ``site``, ``OFFSET_MM`` out from the scalp, or further until the coil's face and rims
    clear the scalp by ``MIN_CLEARANCE_MM``."""
    from tmsbot.services.navigator.clearance import offset_for_clearance
    from tmsbot.services.navigator.head_model import ScalpSurface
    from tmsbot.services.navigator.targets import R_SIMNIBS_C

    T_head_c = head.scalp_target(site)  # C: z into the head, at the scalp
    M = invert(T_head_mri) @ T_head_c
    M[:3, :3] = M[:3, :3] @ R_SIMNIBS_C.T
    M[:3, 3] = 1e3 * M[:3, 3] - OFFSET_MM * M[:3, 2]
    scalp = ScalpSurface(head_in_mri_mm(head, T_head_mri), head.triangles, "simulator's head")
    M, _ = offset_for_clearance(M, scalp, MIN_CLEARANCE_MM)
    return M


def coil_offset_mm(head, T_head_mri: np.ndarray, matsimnibs: np.ndarray, site: str = "c3"):
    """How far out (mm) along its z the planned coil centre is from the simulator's scalp
    point at ``site``."""
    skin_mm = 1e3 * (invert(T_head_mri) @ head.scalp_target(site))[:3, 3]
    return float((skin_mm - np.asarray(matsimnibs)[:3, 3]) @ np.asarray(matsimnibs)[:3, 2])


def write_example(out_dir: str | Path, head: str = "average", head_seed: int = 0) -> dict:
    """Write the T1, the target and the truth for library head ``head``; their paths."""
    from tmsbot.services.navigator.target_formats import matsimnibs

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    phantom = t1_phantom(head, seed=head_seed, voxel_mm=VOXEL_MM, noise=NOISE)
    t1 = phantom.save(out / f"t1_{head}.nii.gz")
    M = example_target(phantom.head, phantom.T_head_mri)
    offset_mm = coil_offset_mm(phantom.head, phantom.T_head_mri, M)
    target = out / f"target_{head}_c3.json"
    matsimnibs.write(target, [("C3", M)])
    truth = out / f"truth_{head}.json"
    truth.write_text(
        json.dumps(
            {
                "head": head,
                "head_seed": head_seed,
                "T_head_mri": phantom.T_head_mri.tolist(),
                "what": "MRI world (RAS, m) into the simulator's head frame H (m); the "
                f"target C3, coil {offset_mm:.2f} mm out, cortical point {DEPTH_MM:g} mm below "
                "the scalp",
                "cortex_depth_below_coil_mm": round(offset_mm + DEPTH_MM, 3),
            },
            indent=1,
        )
        + "\n"
    )
    return {"mri": t1, "target": target, "truth": truth}


def load_truth(path: str | Path) -> np.ndarray:
    """(4, 4) ``T_head_mri`` (MRI metres into the head frame H) of a ``truth_<head>.json``."""
    T = np.array(json.loads(Path(path).read_text())["T_head_mri"], dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{path}: T_head_mri must be (4, 4), got {T.shape}")
    return T


def planned_target_in_head(target_file: str | Path, truth_file: str | Path) -> np.ndarray:
    """(4, 4) the first planned target of ``target_file`` as the coil frame C in the head
    frame H: ``T_head_mri @ T_mri_c_m(matsimnibs)``, the truth the planned coil aims at."""
    from tmsbot.services.navigator.targets import T_mri_c_m, load_targets

    if not truth_file:
        raise ValueError("a planned target in the simulator needs mri_truth_file (T_head_mri)")
    M = load_targets(target_file)[0].matsimnibs
    return load_truth(truth_file) @ T_mri_c_m(M)


def main(argv: list[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out_dir")
    parser.add_argument("--head", default="average")
    parser.add_argument("--head-seed", type=int, default=0)
    args = parser.parse_args(argv)
    for what, path in write_example(args.out_dir, args.head, args.head_seed).items():
        print(f"{what}: {path}")


if __name__ == "__main__":
    main()
