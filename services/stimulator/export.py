"""A session's pulses in the navigators' file formats, and importers that read them back.

- Localite ``TriggerMarkers`` XML: a ``TriggerMarkerList`` (``coordinateSpace``) of
  ``TriggerMarker`` elements (``description``, ``recordingTime`` in ms from the first
  pulse), each with ``ResponseValues`` (``Value key="valueA"``: di/dt in A/us, ``NaN`` when
  unknown, as here; ``key="amplitudeA"``: intensity in %MSO) and a ``Matrix4D``
  (``data00`` .. ``data33``, millimetres). Localite's coil axes are SimNIBS's with x and z
  swapped and y flipped: ``M_localite = M_simnibs @ F``, F its own inverse. Written from the
  structure SimNIBS's reader expects (simnibs/simnibs, ``simnibs/utils/nnav.py``,
  ``localite._parse_localite_xml`` and ``_simnibs2localite``), so SimNIBS's own
  ``localite().read`` turns this file into a ``TMSLIST`` of ``matsimnibs`` positions.
- Brainsight samples: tab-separated text, ``#`` header lines (version, coordinate system,
  units, encoding) then ``# Sample Name`` and one row per sample: ``Loc. X/Y/Z`` (mm),
  ``m0n0 .. m2n2`` (column ``mK`` = the K-th coil axis, components ``n0..n2``),
  ``Dist. to Target``, ``Target Error``, ``Angular Error``, ``Twist Error``, ``Stim. Power``,
  ``Date``, ``Time``. Brainsight's coil axes are SimNIBS's with x and z flipped
  (``M_simnibs = M_brainsight @ diag(-1, 1, -1, 1)``). Header and matrix layout from
  SimNIBS's reader (simnibs/simnibs ``simnibs/utils/nnav.py``, ``brainsight.read`` and
  ``_transform_brainsight``); the error columns' meaning from kohl-carmen/TMS-EEG
  ``Neuronavigation.m``.
- SimNIBS positions: JSON ``{"units": "mm", "frame": ..., "positions": [{"name", "matsimnibs"
  (4 x 4), "didt", "intensity_pct_mso", "time_ms"}]}`` for a script's
  ``POSITION.matsimnibs``.

Frames: until the coil poses are registered to an MRI, the exported frame is the head
tracker's reference frame H (``coordinate space`` says so: ``tmsbot:head``), in mm. The coil's
own axes are taken as SimNIBS's (+z into the head, y along the coil's y). SimNIBS's readers
refuse a Brainsight file not in ``NIfTI:Aligned`` or a Localite one not ``RAS``/``LPS``: pass
that space once the poses are in the MRI's frame.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from tmsbot.schemas.stimulation import Pulse

#: Localite <-> SimNIBS coil axes (simnibs/utils/nnav.py: localite._simnibs2localite).
F_LOCALITE = np.array([[0, 0, 1, 0], [0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
#: Brainsight <-> SimNIBS coil axes (simnibs/utils/nnav.py: brainsight._simnibs2brainsight).
F_BRAINSIGHT = np.diag([-1.0, 1.0, -1.0, 1.0])
HEAD_SPACE = "tmsbot:head"
BRAINSIGHT_COLUMNS = (
    "Sample Name", "Session Name", "Index", "Assoc. Target", "Loc. X", "Loc. Y", "Loc. Z",
    "m0n0", "m0n1", "m0n2", "m1n0", "m1n1", "m1n2", "m2n0", "m2n1", "m2n2",
    "Dist. to Target", "Target Error", "Angular Error", "Twist Error", "Stim. Power",
    "Date", "Time",
)  # fmt: skip


@dataclass(frozen=True)
class ExportedPulse:
    """A pulse as the files hold it: ``matsimnibs`` (4, 4) in mm, SimNIBS coil axes."""

    name: str
    time_ms: float
    intensity_pct_mso: float
    matsimnibs: np.ndarray
    distance_mm: float = math.nan
    target_error_mm: float = math.nan
    angular_error_deg: float = math.nan
    twist_error_deg: float = math.nan


def exported(pulses: list[Pulse]) -> list[ExportedPulse]:
    """The pulses with a head-frame coil pose, as :class:`ExportedPulse` (mm, ms from the
    first pulse). Pulses without one (no head pose at the time) are left out."""
    with_pose = [p for p in pulses if p.T_head_coil is not None]
    if not with_pose:
        return []
    t0 = with_pose[0].header.stamp_ns
    out = []
    for p in with_pose:
        M = p.T_head_coil.to_matrix()
        M[:3, 3] *= 1e3
        e = p.error
        out.append(
            ExportedPulse(
                name=f"pulse_{p.index:04d}",
                time_ms=(p.header.stamp_ns - t0) / 1e6,
                intensity_pct_mso=p.intensity_pct_mso,
                matsimnibs=M,
                distance_mm=e.distance_mm if e else math.nan,
                target_error_mm=e.target_error_mm if e else math.nan,
                angular_error_deg=e.angular_error_deg if e else math.nan,
                twist_error_deg=e.twist_error_deg if e else math.nan,
            )
        )
    return out


def write_localite(pulses: list[ExportedPulse], path: Path, space: str = HEAD_SPACE) -> Path:
    root = ET.Element("TriggerMarkerList", coordinateSpace=space)
    root.append(ET.Comment(" written by tmsbot: one TriggerMarker per TMS pulse "))
    for p in pulses:
        marker = ET.SubElement(
            root, "TriggerMarker", description=p.name, recordingTime=f"{round(p.time_ms)}"
        )
        values = ET.SubElement(marker, "ResponseValues")
        ET.SubElement(values, "Value", key="valueA", response="NaN")
        ET.SubElement(values, "Value", key="amplitudeA", response=f"{p.intensity_pct_mso:g}")
        M = p.matsimnibs @ F_LOCALITE
        ET.SubElement(
            marker,
            "Matrix4D",
            {f"data{i}{j}": f"{M[i, j]:+.17f}" for i in range(4) for j in range(4)},
        )
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)
    return path


def read_localite(path: Path) -> list[ExportedPulse]:
    """TriggerMarkers back as :class:`ExportedPulse` (SimNIBS coil axes, mm)."""
    root = ET.parse(path).getroot()
    if root.tag != "TriggerMarkerList":
        raise ValueError(f"{path}: expected a TriggerMarkerList, got <{root.tag}>")
    out = []
    for marker in root.iter("TriggerMarker"):
        m = marker.find("Matrix4D")
        M = np.array([[float(m.get(f"data{i}{j}")) for j in range(4)] for i in range(4)])
        values = {v.get("key"): v.get("response") for v in marker.find("ResponseValues")}
        out.append(
            ExportedPulse(
                name=marker.get("description"),
                time_ms=float(marker.get("recordingTime")),
                intensity_pct_mso=float(values["amplitudeA"]),
                matsimnibs=M @ F_LOCALITE,
            )
        )
    return out


def write_brainsight(
    pulses: list[ExportedPulse],
    path: Path,
    space: str = HEAD_SPACE,
    session: str = "tmsbot",
    start: datetime | None = None,
) -> Path:
    start = start or datetime.now(UTC)
    lines = [
        "# Version: 12",
        f"# Coordinate system: {space}",
        "# Created by: tmsbot",
        "# Units: millimetres, degrees, milliseconds, and microvolts",
        "# Encoding: UTF-8",
        "# Notes: Each column is delimited by a tab. Each value within a column is delimited "
        "by a semicolon.",
        "# " + "\t".join(BRAINSIGHT_COLUMNS),
    ]
    for i, p in enumerate(pulses):
        M = p.matsimnibs @ F_BRAINSIGHT
        when = datetime.fromtimestamp(start.timestamp() + p.time_ms / 1e3, UTC)
        row = [p.name, session, str(i), "target", *(f"{x:.4f}" for x in M[:3, 3])]
        row += [f"{M[n, k]:.6f}" for k in range(3) for n in range(3)]
        row += [f"{x:.4f}" for x in (p.distance_mm, p.target_error_mm, p.angular_error_deg,
                                      p.twist_error_deg)]  # fmt: skip
        row += [f"{p.intensity_pct_mso:g}", when.strftime("%Y-%m-%d"),
                when.strftime("%H:%M:%S.%f")[:-3]]  # fmt: skip
        lines.append("\t".join(row))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def read_brainsight(path: Path) -> list[ExportedPulse]:
    """Brainsight samples back as :class:`ExportedPulse` (SimNIBS coil axes, mm); ``time_ms``
    from the first sample's date and time."""
    columns, rows = None, []
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("# Sample Name"):
            columns = line[2:].split("\t")
        elif line.startswith("#"):
            if columns is not None:
                break  # the next table (Brainsight writes several)
        elif columns is not None and line.strip():
            rows.append(dict(zip(columns, line.split("\t"), strict=True)))
    if columns is None:
        raise ValueError(f"{path}: no '# Sample Name' table")
    out, t0 = [], None
    for r in rows:
        M = np.eye(4)
        M[:3, 3] = [float(r[f"Loc. {a}"]) for a in "XYZ"]
        for k in range(3):
            M[:3, k] = [float(r[f"m{k}n{n}"]) for n in range(3)]
        when = datetime.strptime(f"{r['Date']} {r['Time']}", "%Y-%m-%d %H:%M:%S.%f")
        t0 = t0 or when
        out.append(
            ExportedPulse(
                name=r["Sample Name"],
                time_ms=(when - t0).total_seconds() * 1e3,
                intensity_pct_mso=float(r["Stim. Power"]),
                matsimnibs=M @ F_BRAINSIGHT,
                distance_mm=float(r["Dist. to Target"]),
                target_error_mm=float(r["Target Error"]),
                angular_error_deg=float(r["Angular Error"]),
                twist_error_deg=float(r["Twist Error"]),
            )
        )
    return out


def write_simnibs(pulses: list[ExportedPulse], path: Path, space: str = HEAD_SPACE) -> Path:
    doc = {
        "units": "mm",
        "frame": space,
        "positions": [
            {
                "name": p.name,
                "time_ms": p.time_ms,
                "intensity_pct_mso": p.intensity_pct_mso,
                "didt": None,
                "matsimnibs": p.matsimnibs.tolist(),
            }
            for p in pulses
        ],
    }
    path.write_text(json.dumps(doc, indent=1))
    return path


def read_simnibs(path: Path) -> list[ExportedPulse]:
    doc = json.loads(path.read_text())
    return [
        ExportedPulse(
            name=p["name"],
            time_ms=p["time_ms"],
            intensity_pct_mso=p["intensity_pct_mso"],
            matsimnibs=np.array(p["matsimnibs"], dtype=float),
        )
        for p in doc["positions"]
    ]


def write_all(pulses: list[Pulse], folder: Path, space: str = HEAD_SPACE) -> list[Path]:
    """The three files of a session's pulses in ``folder`` (Localite's name pattern
    ``TriggerMarkers_Coil0_<yyyymmddHHMMSSfff>.xml``, which SimNIBS parses for the date)."""
    rows = exported(pulses)
    start = datetime.fromtimestamp(pulses[0].header.stamp_ns / 1e9, UTC) if pulses else None
    stamp = (start or datetime.now(UTC)).strftime("%Y%m%d%H%M%S%f")[:-3]
    return [
        write_localite(rows, folder / f"TriggerMarkers_Coil0_{stamp}.xml", space),
        write_brainsight(rows, folder / "brainsight_samples.txt", space, start=start),
        write_simnibs(rows, folder / "matsimnibs.json", space),
    ]
