"""The one door from the product to the simulator: a ``tmsbot.sim`` name looked up at run time.

The product imports no simulator module (``tests/test_import_graph.py`` holds it to that): the
dependency points from the simulator to the product. Where a product feature has a simulated
counterpart (the depth calibration from rendered boards, the simulated head drawn in Foxglove),
it asks for it here, by name, when it is needed, and carries on without it (or says so) on an
install without the simulator's libraries.
"""

from __future__ import annotations

import importlib
from typing import Any

#: The simulator's package.
SIM_PACKAGE = "tmsbot.sim"


class SimulatorMissingError(ImportError):
    """The simulator, or a library it needs, is not installed here."""


def simulator_attr(module: str, name: str) -> Any:
    """``tmsbot.sim.<module>.<name>``, imported now.

    Parameters
    ----------
    module
        Module under the simulator's package, e.g. ``"depth_calibration"``.
    name
        Attribute of that module.

    Raises
    ------
    SimulatorMissingError
        If the module (or a library it imports) cannot be imported.
    AttributeError
        If the module has no ``name`` (a programming error, not a missing install).
    """
    try:
        found = importlib.import_module(f"{SIM_PACKAGE}.{module}")
    except ImportError as error:
        message = f"{SIM_PACKAGE}.{module} cannot be imported: {error}"
        raise SimulatorMissingError(message) from error
    return getattr(found, name)
