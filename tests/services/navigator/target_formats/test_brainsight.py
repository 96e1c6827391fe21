"""Brainsight export: coordinate systems, version 14, samples, column layout."""

from __future__ import annotations

import numpy as np
import pytest

from tmsbot.services.navigator.target_formats import brainsight

HEADER = (
    "# Target Name\tLoc. X\tLoc. Y\tLoc. Z\tm0n0\tm0n1\tm0n2\tm1n0\tm1n1\tm1n2\tm2n0\tm2n1\tm2n2"
)


def _file(tmp_path, version: int, space: str, rows: list[str], samples: list[str] = ()):
    text = f"# Version: {version}\n# Coordinate system: {space}\n# Units: millimetres\n"
    text += "# Encoding: UTF-8\n" + HEADER + "\n" + "".join(r + "\n" for r in rows)
    if samples:
        text += HEADER.replace("Target", "Sample") + "\n" + "".join(r + "\n" for r in samples)
    path = tmp_path / "export.txt"
    path.write_text(text, encoding="utf-8")
    return path


def test_columns_are_axes_and_axes_are_converted(tmp_path):
    # Brainsight coil x = (1, 0, 0), y = (0, 1, 0), z = (0, 0, 1) at (1, 2, 3): SimNIBS's x and z
    # are reversed.
    row = "t\t1\t2\t3\t1\t0\t0\t0\t1\t0\t0\t0\t1"
    ((name, M),) = brainsight.read(_file(tmp_path, 13, "NIfTI:Aligned", [row]))
    np.testing.assert_allclose(M[:3, :3], np.diag([-1.0, 1.0, -1.0]))
    np.testing.assert_allclose(M[:3, 3], [1.0, 2.0, 3.0])
    # m{column}n{row}: m0n1 is the x axis' second component.
    row = "t\t0\t0\t0\t0\t1\t0\t-1\t0\t0\t0\t0\t1"
    ((_, M),) = brainsight.read(_file(tmp_path, 12, "NIfTI:Aligned", [row]))
    np.testing.assert_allclose(M[:3, 0], [0.0, -1.0, 0.0])


def test_version_14_and_samples(tmp_path):
    row = "t\t1\t2\t3\t1\t0\t0\t0\t1\t0\t0\t0\t1"
    path = _file(tmp_path, 14, "NIfTI:Q:Aligned", [row], samples=["s1" + row[1:]])
    assert [n for n, _ in brainsight.read(path)] == ["t", "sample:s1"]


@pytest.mark.parametrize(
    ("version", "space"), [(13, "Brainsight"), (12, "World"), (14, "NIfTI:Aligned")]
)
def test_other_spaces_are_refused(tmp_path, version, space):
    row = "t\t1\t2\t3\t1\t0\t0\t0\t1\t0\t0\t0\t1"
    with pytest.raises(ValueError, match=f"coordinate system '{space}'.*not the T1's world"):
        brainsight.read(_file(tmp_path, version, space, [row]))


def test_not_a_brainsight_file(tmp_path):
    (tmp_path / "x.txt").write_text("hello\n")
    with pytest.raises(ValueError, match="not a Brainsight export"):
        brainsight.read(tmp_path / "x.txt")
