"""The bus flags every ``tmsbot`` command shares, declared once: the option types, the
settings they make (:func:`bus_settings`) and a decorator that adds them to a command
(:func:`bus_options`), as zenoh-python's examples declare their connection flags in one place.

A module of its own, importing only typer, so that command modules mounted by
``services/cli.py`` (the calibrator's, the recorder's, the viewer's) take them without
importing the main CLI while it is being imported.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

RigOpt = Annotated[str | None, typer.Option("--rig", help="Rig name: the second key chunk.")]
ModeOpt = Annotated[str | None, typer.Option("--mode", help="zenoh mode: peer, client, router.")]
ConnectOpt = Annotated[
    list[str] | None, typer.Option("--connect", "-e", help="Endpoint to connect to (repeat).")
]
ListenOpt = Annotated[
    list[str] | None, typer.Option("--listen", "-l", help="Endpoint to listen on (repeat).")
]
ConfigOpt = Annotated[Path | None, typer.Option("--config", "-c", help="zenoh JSON5 config.")]

#: The flags by parameter name, in the order they are shown.
BUS_FLAGS: dict[str, Any] = {
    "rig": RigOpt,
    "mode": ModeOpt,
    "connect": ConnectOpt,
    "listen": ListenOpt,
    "config": ConfigOpt,
}


def bus_settings(
    rig: str | None = None,
    mode: str | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    config: Path | None = None,
):
    """BusSettings from env, with any flag given overriding it."""
    from tmsbot.services.bus import BusSettings

    overrides = {
        "rig": rig,
        "mode": mode,
        "connect": connect or None,
        "listen": listen or None,
        "config_file": config,
    }
    return BusSettings(**{k: v for k, v in overrides.items() if v is not None})


def bus_options(*, mode: bool = True, listen: bool = True) -> Callable:
    """Give a typer command the bus flags and hand it one ``bus_config`` (``BusSettings``).

    The command declares a ``bus_config`` parameter instead of the five flags; ``--rig``,
    ``--connect`` and ``--config`` are always added, ``--mode`` and ``--listen`` unless turned
    off (commands that only look at a running bus). Put it between ``@app.command()`` and the
    function.

    Raises
    ------
    TypeError
        If the command has no ``bus_config`` parameter, or already has a parameter of a flag's name.
    """
    flags = {
        name: option
        for name, option in BUS_FLAGS.items()
        if (name != "mode" or mode) and (name != "listen" or listen)
    }

    def decorate(command: Callable) -> Callable:
        signature = inspect.signature(command)
        if "bus_config" not in signature.parameters:
            raise TypeError(f"{command.__name__} must take a 'bus_config' parameter")
        clash = set(flags) & set(signature.parameters)
        if clash:
            raise TypeError(f"{command.__name__} declares {sorted(clash)} itself")

        @functools.wraps(command)
        def wrapper(*args, **kwargs):
            given = {name: kwargs.pop(name, None) for name in flags}
            return command(*args, bus_config=bus_settings(**given), **kwargs)

        kept = [p for p in signature.parameters.values() if p.name != "bus_config"]
        added = [
            inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=option)
            for name, option in flags.items()
        ]
        wrapper.__signature__ = signature.replace(parameters=kept + added)
        # typer reads the annotations through typing.get_type_hints, which resolves the
        # command's own (string) annotations in the command's module via __wrapped__.
        wrapper.__annotations__ = {
            k: v for k, v in command.__annotations__.items() if k != "bus_config"
        } | flags
        return wrapper

    return decorate
