"""Tests for services/cli_options.py: the bus flags declared once and added by a decorator."""

from __future__ import annotations

from typing import Annotated

import pytest
import typer
from typer.testing import CliRunner

from tmsbot.services.cli_options import bus_options


def _app(**options) -> tuple[typer.Typer, list]:
    app = typer.Typer()
    seen: list = []

    @app.command()
    @bus_options(**options)
    def show(
        name: Annotated[str, typer.Argument(help="A positional argument stays.")],
        bus_config,
        count: Annotated[int, typer.Option(help="An option stays.")] = 1,
    ) -> None:
        seen.append((name, count, bus_config))

    return app, seen


def test_the_flags_become_one_bus_settings(monkeypatch):
    monkeypatch.delenv("TMSBOT_BUS_RIG", raising=False)
    app, seen = _app()
    args = [
        "x",
        "--count",
        "3",
        "--rig",
        "lab1",
        "-e",
        "tcp/127.0.0.1:7447",
        "-e",
        "tcp/10.0.0.2:7447",
    ]
    result = CliRunner().invoke(app, [*args, "--mode", "client", "-l", "tcp/127.0.0.1:0"])
    assert result.exit_code == 0, result.output
    ((name, count, bus),) = seen
    assert (name, count, bus.rig, bus.mode) == ("x", 3, "lab1", "client")
    assert bus.connect == ["tcp/127.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert bus.listen == ["tcp/127.0.0.1:0"] and bus.config_file is None


def test_no_flag_keeps_the_environment(monkeypatch):
    monkeypatch.setenv("TMSBOT_BUS_RIG", "envrig")
    app, seen = _app()
    assert CliRunner().invoke(app, ["y"]).exit_code == 0
    assert seen[0][2].rig == "envrig"


def test_a_watching_command_has_no_mode_or_listen():
    app, seen = _app(mode=False, listen=False)
    result = CliRunner().invoke(app, ["z", "--mode", "client"])
    assert result.exit_code == 2 and "No such option" in result.output
    assert CliRunner().invoke(app, ["z", "--rig", "r2"]).exit_code == 0
    assert seen[0][2].rig == "r2"


def test_a_command_must_take_bus_and_not_declare_the_flags():
    with pytest.raises(TypeError, match="must take a 'bus_config' parameter"):
        bus_options()(lambda name: None)
    with pytest.raises(TypeError, match=r"declares \['rig'\] itself"):
        bus_options()(lambda bus_config, rig=None: None)
