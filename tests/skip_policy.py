"""The suite's skip policy, a pytest plugin: where a skipped test counts as a failure.

Under CI (``CI`` set, as ``.ci/run`` runs: every extra of ``.[dev]`` installed, as root) no test
may go untested by a missing package or privilege; as root, a test marked ``privileged``
(network namespaces, real-time scheduling) never skips. Loaded by tests/conftest.py.
"""

from __future__ import annotations

import os

import pytest


def _skip_must_fail(item) -> bool:
    """Whether a skip of ``item`` is a failure here: under CI (``CI`` set, as ``.ci/run`` is
    run: every extra of ``.[dev]`` installed, as root) no test may go untested by a missing
    package or privilege, and as root a test marked ``privileged`` never skips."""
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        return True
    return item.get_closest_marker("privileged") is not None and os.geteuid() == 0


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.skipped and not hasattr(report, "wasxfail") and _skip_must_fail(item):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = f"skipped where it must run (CI, or root for a privileged test): {reason}"
