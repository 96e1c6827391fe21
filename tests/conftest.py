"""Shared fixtures: a free loopback port, bus settings for it, processes always reaped."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tmsbot.services.bus import BusSettings

from support import Processes, connect_bus, free_port, listen_bus

# Where a skip is a failure (CI, root): tests/skip_policy.py.
pytest_plugins = ["skip_policy"]


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def listen_settings(port: int) -> BusSettings:
    """Bus settings of the session that listens on ``port`` (multicast off, loopback only)."""
    return listen_bus(port)


@pytest.fixture
def connect_settings(port: int) -> BusSettings:
    """Bus settings of a session that connects to ``port``."""
    return connect_bus(port)


@pytest.fixture
def processes() -> Iterator[Processes]:
    procs = Processes()
    try:
        yield procs
    finally:
        procs.reap()


def pytest_collection_modifyitems(config, items):
    """The fault suite last: it keeps one whole stack running until the session ends, and no
    other test should share the two cores with it (the closed-loop test would starve)."""
    items.sort(key=lambda item: "/tests/faults/" in str(item.path))
