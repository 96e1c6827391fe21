"""``robots.json``: the two robots, the phantom's base and head mount with their covariance, and
the target marked on the phantom (what ``tmsbot calibrate robots`` writes, ``tmsbot evaluate``
reads)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tmsbot.services.evaluation.evaluate import RobotsCalibration

FORMAT = "tmsbot-robots/1"


def to_dict(cal: RobotsCalibration, extra: dict | None = None) -> dict:
    return {
        "format": FORMAT,
        "coil": {"model": cal.coil_model, "T_flange_coil": cal.T_flange_coil.tolist()},
        "phantom": {
            "model": cal.phantom_model,
            "T_base_phantombase": cal.T_base_phantombase.tolist(),
            "T_flange_head": cal.T_flange_head.tolist(),
            "covariance": cal.covariance.tolist(),
            "covariance_parameters": "rotation vector (rad), translation (m) of "
            "T_base_phantombase (left), then of T_flange_head (right)",
        },
        "T_head_target": cal.T_head_target.tolist(),
        **(extra or {}),
    }


def from_dict(data: dict) -> RobotsCalibration:
    if data.get("format") != FORMAT:
        raise ValueError(f"robots file format must be {FORMAT!r}, got {data.get('format')!r}")
    try:
        p, c = data["phantom"], data["coil"]
        return RobotsCalibration(
            coil_model=c["model"],
            phantom_model=p["model"],
            T_flange_coil=np.asarray(c["T_flange_coil"], dtype=np.float64),
            T_base_phantombase=np.asarray(p["T_base_phantombase"], dtype=np.float64),
            T_flange_head=np.asarray(p["T_flange_head"], dtype=np.float64),
            T_head_target=np.asarray(data["T_head_target"], dtype=np.float64),
            covariance=np.asarray(p.get("covariance", np.zeros((12, 12))), dtype=np.float64),
        )
    except KeyError as error:
        raise ValueError(f"robots file lacks {error}") from None


def save(path: str | Path, cal: RobotsCalibration, extra: dict | None = None) -> None:
    Path(path).write_text(json.dumps(to_dict(cal, extra), indent=2) + "\n")


def load(path: str | Path) -> RobotsCalibration:
    path = Path(path)
    if not path.exists():
        raise ValueError(f"robots file {path} does not exist")
    return from_dict(json.loads(path.read_text()))
