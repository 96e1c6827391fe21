"""Planned targets: every format's write -> read round trip, the fixtures of each format decoded
to the same C3 pose, a target from a cortical point and a handle direction."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.services.navigator.target_formats import (
    FORMATS,
    ant,
    brainsight,
    invesalius,
    localite,
    matsimnibs,
    simnibs_mat,
)
from tmsbot.services.navigator.targets import (
    T_mri_c_m,
    T_mri_coil_m,
    TargetRefusedError,
    checked,
    load_targets,
    scalp_normal,
    target_depth_point,
    target_from_cortical_point,
)

FIXTURES = Path(__file__).parent / "fixtures"
IMAGE = json.loads((FIXTURES / "invesalius_image.json").read_text())


def _random_poses(n: int, seed: int) -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        M = np.eye(4)
        M[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        M[:3, 3] = rng.uniform(-120.0, 120.0, 3)
        out.append((f"T{k}", M))
    return out


WRITERS = {
    "matsimnibs.json": lambda p, t: matsimnibs.write(p, t),
    "matsimnibs.csv": lambda p, t: matsimnibs.write(p, t),
    "simnibs_simulation_0001.mat": lambda p, t: simnibs_mat.write(p, t),
    "InstrumentMarker_ras.xml": lambda p, t: localite.write(p, t, "RAS"),
    "InstrumentMarker_lps.xml": lambda p, t: localite.write(p, t, "LPS"),
    "brainsight.txt": lambda p, t: brainsight.write(p, t),
    "targets.mrk": lambda p, t: ant.write(p, t),
    "markers.mkss": lambda p, t: invesalius.write(p, t, np.array(IMAGE["affine"]), IMAGE["shape"]),
}


@pytest.mark.parametrize("filename", sorted(WRITERS))
def test_round_trip_every_format(tmp_path, filename):
    poses = _random_poses(3, seed=len(filename))
    path = tmp_path / filename
    WRITERS[filename](path, poses)
    loaded = load_targets(path)
    assert [t.name for t in loaded] == [n for n, _ in poses]
    for t, (_, M) in zip(loaded, poses, strict=True):
        np.testing.assert_allclose(t.matsimnibs, M, rtol=0.0, atol=1e-9)


# Each fixture is laid out as that format's public writer writes it (see each fixture's
# first lines and the format module's docstring); all hold the same C3 target.
FIXTURE_FILES = {
    "InstrumentMarker20261224043000000.xml": 1e-12,  # Localite, LPS, 17 decimals
    "brainsight_targets.txt": 1e-4,  # Brainsight v12, 4 decimals as SimNIBS writes
    "ant_targets.mrk": 1e-12,
    "matsimnibs_c3.csv": 1e-6,  # numpy.savetxt, 6 decimals
    "invesalius_markers.mkss": 1e-9,
}


@pytest.mark.parametrize("filename", sorted(FIXTURE_FILES))
def test_fixtures_decode_to_the_planned_c3_and_pass_the_checks(filename, c3, scalp):
    targets = load_targets(FIXTURES / filename)
    assert len(targets) == 1
    np.testing.assert_allclose(targets[0].matsimnibs, c3, atol=FIXTURE_FILES[filename])
    (t,) = checked(targets, scalp, expected_side="left")
    assert t.checks["side"] == "left"
    assert 3.0 < t.checks["scalp_distance_mm"] < 6.0  # 4 mm out, the mesh's facets
    assert t.checks["normal_angle_deg"] < 5.0


def test_a_fixture_on_the_other_side_is_refused(c3, scalp):
    targets = load_targets(FIXTURES / "ant_targets.mrk")
    with pytest.raises(TargetRefusedError, match="declared on the right hemisphere.*to the left"):
        checked(targets, scalp, expected_side="right")


def test_load_targets_refusals(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_targets(tmp_path / "nothing.xml")
    (tmp_path / "plan.docx").write_text("x")
    with pytest.raises(ValueError, match="unknown target file suffix '.docx'"):
        load_targets(tmp_path / "plan.docx")
    assert set(FORMATS) == {
        "matsimnibs", "simnibs_mat", "localite", "brainsight", "ant", "invesalius"
    }  # fmt: skip


def test_target_from_cortical_point(scalp):
    # A cortical point 20 mm under the left motor area; handle towards the back of the head.
    rng = np.random.default_rng(4)
    i = int(np.argmin(np.linalg.norm(scalp.vertices_mm - [-60.0, 10.0, 100.0], axis=1)))
    skin, n = scalp.vertices_mm[i], scalp.vertex_normals[i]
    cortex = skin - 20.0 * n + rng.normal(0.0, 0.5, 3)
    t = target_from_cortical_point(scalp, cortex, handle_direction=[0.0, -1.0, 0.0], offset_mm=6.0)
    M = t.matsimnibs
    np.testing.assert_allclose(M[:3, :3].T @ M[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(M[:3, :3]) > 0.0
    assert M[:3, 2] @ -n > np.cos(np.radians(10.0))  # z into the head along the normal
    assert M[:3, 1] @ [0.0, -1.0, 0.0] > 0.7  # y along the handle, posterior
    _, d = scalp.nearest(M[:3, 3])
    assert 5.0 < d[0] < 6.5  # 6 mm out (nearest vertex, ~1.5 mm facets)
    below = target_depth_point(M, 26.0)
    assert np.linalg.norm(below - cortex) < 4.0
    (ok,) = checked([t], scalp, expected_side="left")
    assert ok.checks["side"] == "left"
    np.testing.assert_allclose(T_mri_coil_m(M)[:3, 3], M[:3, 3] / 1000.0)


def test_cortical_point_refusals(scalp):
    p = scalp.vertices_mm[0]
    with pytest.raises(ValueError, match="cortex_mm must be"):
        target_from_cortical_point(scalp, [np.nan, 0, 0], [0, 1, 0])
    with pytest.raises(ValueError, match="offset_mm must be >= 0"):
        target_from_cortical_point(scalp, p, [0, 1, 0], offset_mm=-1.0)
    i, _ = scalp.nearest(p)
    n = scalp_normal(scalp, int(i[0])) + [0.0, 0.02, 0.0]  # 1 deg off the normal
    with pytest.raises(ValueError, match="within 5 deg of the scalp's normal"):
        target_from_cortical_point(scalp, p, n, offset_mm=0.0)


def test_the_projects_coil_frame_from_matsimnibs(c3):
    # C: z toward the head as SimNIBS's z, the handle along C's -x = SimNIBS's +y.
    T = T_mri_c_m(c3)
    np.testing.assert_allclose(T[:3, 2], c3[:3, 2], atol=1e-12)
    np.testing.assert_allclose(-T[:3, 0], c3[:3, 1], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], c3[:3, 3] * 1e-3, atol=1e-15)
    assert np.linalg.det(T[:3, :3]) > 0.0
