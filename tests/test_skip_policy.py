"""Tests of tests/skip_policy.py: a skip fails under CI, and a privileged skip fails as root."""

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).parent

SKIPPING = """
import pytest

@pytest.mark.privileged
def test_privileged():
    pytest.skip("pretend no root")

def test_plain():
    pytest.skip("pretend a missing package")
"""


def _run(tmp_path: Path, ci: bool) -> str:
    (tmp_path / "test_skipping.py").write_text(SKIPPING)
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n    privileged: needs root\n")
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["PYTHONPATH"] = str(TESTS)
    if ci:
        env["CI"] = "true"
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "skip_policy", "-q", "-p", "no:cacheprovider",
         str(tmp_path)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60,
    )  # fmt: skip
    return done.stdout.strip().splitlines()[-1]


def test_every_skip_fails_under_ci(tmp_path):
    assert _run(tmp_path, ci=True).startswith("2 failed"), _run(tmp_path, ci=True)


def test_outside_ci_only_a_privileged_skip_as_root_fails(tmp_path):
    last = _run(tmp_path, ci=False)
    if os.geteuid() == 0:
        assert "1 failed, 1 skipped" in last, last
    else:
        assert "2 skipped" in last, last
