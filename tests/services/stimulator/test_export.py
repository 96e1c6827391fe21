"""Tests of services/stimulator/export.py: Localite, Brainsight and SimNIBS round trips."""

import re
from datetime import datetime

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.schemas import Header, Pose
from tmsbot.schemas.geometry import make_transform
from tmsbot.schemas.stimulation import Pulse, PulseError
from tmsbot.services.stimulator import export
from tmsbot.services.stimulator.record import navigator_error


def session(n=12, seed=5):
    rng = np.random.default_rng(seed)
    T_target = make_transform(Rotation.from_rotvec([np.pi, 0, 0]).as_matrix(), [0, 0, 0.12])
    pulses, t0 = [], 1_766_000_000_000_000_000
    for i in range(n):
        T = T_target @ make_transform(
            Rotation.from_rotvec(rng.normal(scale=0.02, size=3)).as_matrix(),
            rng.normal(scale=0.0008, size=3),
        )
        e = navigator_error(T, T_target)
        pulses.append(
            Pulse(
                header=Header(stamp_ns=t0 + i * 200_000_000 + 7_000_000 * (i % 3), seq=i,
                              frame_id="head"),
                index=i, protocol="itbs", backend="sim", intensity_pct_mso=48.0 + i % 2,
                enabled=True, on_target=True, T_head_coil=Pose.from_matrix(T),
                error=PulseError(**e.__dict__),
            )
        )  # fmt: skip
    return pulses


def test_every_format_loads_back_at_the_same_coil_poses(tmp_path):
    pulses = session()
    paths = export.write_all(pulses, tmp_path)
    M_true = np.stack([p.T_head_coil.to_matrix() for p in pulses])
    M_true[:, :3, 3] *= 1e3
    readers = {".xml": export.read_localite, ".txt": export.read_brainsight,
               ".json": export.read_simnibs}  # fmt: skip
    t_true_ms = [(p.header.stamp_ns - pulses[0].header.stamp_ns) / 1e6 for p in pulses]
    for path in paths:
        back = readers[path.suffix](path)
        assert [b.name for b in back] == [f"pulse_{i:04d}" for i in range(len(pulses))]
        M = np.stack([b.matsimnibs for b in back])
        # Positions within 0.01 mm (Brainsight keeps 4 decimals of a mm), axes within 1e-5.
        np.testing.assert_allclose(M[:, :3, 3], M_true[:, :3, 3], atol=1e-2)
        np.testing.assert_allclose(M[:, :3, :3], M_true[:, :3, :3], atol=1e-5)
        np.testing.assert_allclose([b.time_ms for b in back], t_true_ms, atol=1.0)
        assert [b.intensity_pct_mso for b in back] == [p.intensity_pct_mso for p in pulses]
    sample = export.read_brainsight(paths[1])
    np.testing.assert_allclose([s.distance_mm for s in sample],
                               [p.error.distance_mm for p in pulses], atol=1e-4)  # fmt: skip
    np.testing.assert_allclose([s.twist_error_deg for s in sample],
                               [p.error.twist_error_deg for p in pulses], atol=1e-4)  # fmt: skip


def test_files_follow_the_navigators_conventions(tmp_path):
    pulses = session(3)
    xml, txt, _ = export.write_all(pulses, tmp_path)
    # SimNIBS's reader takes the date from the file name (nnav.py: localite.read).
    stamp = re.findall(r"TriggerMarkers_Coil\d_(\d*).xml", xml.name)[0]
    datetime.strptime(stamp, "%Y%m%d%H%M%f")
    text = xml.read_text()
    assert 'coordinateSpace="tmsbot:head"' in text and 'key="amplitudeA" response="48"' in text
    # Localite's x axis is the coil's z (SimNIBS's): data02.. column holds the SimNIBS x axis.
    M = pulses[0].T_head_coil.to_matrix()
    first = export.read_localite(xml)[0].matsimnibs
    np.testing.assert_allclose(first[:3, 2], M[:3, 2], atol=1e-12)
    header = [line for line in txt.read_text().splitlines() if line.startswith("# Sample Name")]
    assert header[0].split("\t")[4:7] == ["Loc. X", "Loc. Y", "Loc. Z"]
    assert "# Coordinate system: tmsbot:head" in txt.read_text()


def test_importers_refuse_what_is_not_theirs(tmp_path):
    bad = tmp_path / "x.xml"
    bad.write_text('<?xml version="1.0"?><InstrumentMarkerList/>')
    with pytest.raises(ValueError, match="expected a TriggerMarkerList"):
        export.read_localite(bad)
    txt = tmp_path / "x.txt"
    txt.write_text("# Version: 12\n# Target Name\tLoc. X\n")
    with pytest.raises(ValueError, match="no '# Sample Name' table"):
        export.read_brainsight(txt)
