"""The bus flags every ``tmsbot`` command shares (typer option types), in one place.

A module of its own, importing only typer, so that command modules mounted by
``services/cli.py`` (the calibrator's, the recorder's, the viewer's) take them without
importing the main CLI while it is being imported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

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
