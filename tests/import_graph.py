"""The import rules of the product, checked on the source text (ast; nothing is imported).

The product is every package mapped in pyproject's ``package-dir`` except the simulator:
``tmsbot.schemas``, ``tmsbot.robot``, ``tmsbot.services``. Its rules:

- **No simulator in the product**: no module of the product imports ``tmsbot.sim`` (at the top
  or inside a function), and none names a ``tmsbot.sim`` module in a string (an
  ``importlib.import_module`` by name) except the places in :data:`SIM_NAMED_IN` that look the
  simulator up at run time, by name, and carry on without it.
- **No sideways imports between services**: a module in a service's room
  (``tmsbot.services.<room>...``) imports no other room. Shared pieces live in ``schemas``,
  ``robot``, the shared modules directly under ``services/`` (``bus``, ``service``, ``ports``)
  or ``services/common/`` (:data:`SHARED`); a room's file-format readers that others read are
  listed in :data:`PUBLISHED`. What puts services together may import any room:
  the rooms in :data:`ASSEMBLERS` (commands, not services on the bus), every room's ``cli``
  module (its ``tmsbot`` sub-commands) and ``services/cli.py`` (a module, not a room).
- **Layers**: ``schemas`` imports nothing of tmsbot but itself; ``robot`` only ``schemas``
  and itself.
"""

from __future__ import annotations

import ast
import re
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

SIM = "tmsbot.sim"
SERVICES = "tmsbot.services"
#: Rooms that assemble services and are none themselves: the operator's demo, the process
#: supervisor, the live Foxglove bridge (the recorder's converter on the live bus).
ASSEMBLERS = frozenset({"demo", "supervisor", "view"})
#: Folders under services/ that hold shared modules, not a service.
SHARED = frozenset({"common"})
#: Modules of a room that other rooms may read, each with why: the file formats a room owns.
#: Kept short; a module here is a candidate for services/common/.
PUBLISHED = {
    "tmsbot.services.recorder.reader": "reading a recording (MCAP): what evaluates one uses it",
}
#: Product modules that may name a simulator module in a string: the table of runnable
#: services and the one run-time door to the simulator.
SIM_NAMED_IN = frozenset({"tmsbot.services.service", "tmsbot.services.common.simulator"})
#: A string that names a simulator module (``tmsbot.sim.x``, ``tmsbot.sim.x:attr``, or the
#: ``tmsbot.sim.`` head of an f-string); prose that mentions one is not matched.
SIM_SPEC = re.compile(r"tmsbot\.sim(\.[\w.]*)?(:\w+)?")
#: What each layer may import of tmsbot (besides itself).
LAYERS = {"tmsbot.schemas": (), "tmsbot.robot": ("tmsbot.schemas",)}


@dataclass(frozen=True)
class Violation:
    """One broken rule: the importing module, its file and line, what it names, which rule."""

    module: str
    path: Path
    line: int
    target: str
    rule: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.module} -> {self.target} ({self.rule})"


def package_dirs(repo: Path) -> dict[str, Path]:
    """``{package: folder}`` from ``[tool.setuptools] package-dir`` of ``repo/pyproject.toml``."""
    config = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]
    return {package: repo / folder for package, folder in config["package-dir"].items()}


def modules(roots: dict[str, Path]) -> Iterator[tuple[str, Path, bool]]:
    """``(module name, file, is a package __init__)`` of every ``.py`` file under the roots."""
    for package, folder in sorted(roots.items()):
        for path in sorted(folder.rglob("*.py")):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            is_init = parts[-1] == "__init__"
            if is_init:
                parts = parts[:-1]
            yield ".".join([package, *parts]), path, is_init


def imports(tree: ast.AST, module: str, is_init: bool) -> Iterator[tuple[int, str]]:
    """``(line, absolute module name)`` of every import in ``tree``, nested ones included;
    ``from a import b`` yields ``a.b`` (b may be a module), relative imports are resolved."""
    package = module if is_init else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            yield node.lineno, prefix
            for alias in node.names:
                yield node.lineno, f"{prefix}.{alias.name}"


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def _room(name: str, rooms: set[str]) -> str | None:
    """The service room of a module name (``tmsbot.services.<room>...`` -> room), if any."""
    parts = name.split(".")
    if len(parts) < 3 or not _within(name, SERVICES) or parts[2] not in rooms:
        return None
    return parts[2]


def check(repo: Path) -> list[Violation]:
    """Every broken import rule in the product under ``repo``."""
    roots = {p: d for p, d in package_dirs(repo).items() if not _within(p, SIM)}
    rooms = {
        name.split(".")[2]
        for name, _, is_init in modules(roots)
        if is_init and _within(name, SERVICES) and name.count(".") == 2
    } - SHARED
    found: list[Violation] = []
    for module, path, is_init in modules(roots):
        rel = path.relative_to(repo)
        tree = ast.parse(path.read_text(), str(path))
        own_room = _room(module, rooms)
        assembles = own_room in ASSEMBLERS or module == f"{SERVICES}.{own_room}.cli"
        for line, target in imports(tree, module, is_init):
            if _within(target, SIM):
                found.append(Violation(module, rel, line, target, "imports the simulator"))
                continue
            for layer, allowed in LAYERS.items():
                if (
                    _within(module, layer)
                    and _within(target, "tmsbot")
                    and not _within(target, layer)
                    and not any(_within(target, a) for a in allowed)
                    and target != "tmsbot"
                ):
                    found.append(Violation(module, rel, line, target, f"{layer} imports up"))
            target_room = _room(target, rooms)
            if (
                own_room is not None
                and not assembles
                and target_room is not None
                and target_room != own_room
                and not any(_within(target, m) for m in PUBLISHED)
            ):
                found.append(Violation(module, rel, line, target, "sideways service import"))
        if module in SIM_NAMED_IN:
            continue
        for node in ast.walk(tree):
            named = isinstance(node, ast.Constant) and isinstance(node.value, str)
            if named and SIM_SPEC.fullmatch(node.value):
                found.append(Violation(module, rel, node.lineno, node.value, "names the simulator"))
    # `from tmsbot.services.x import y` yields both the package and y: report a line once.
    unique = {(v.path, v.line, v.rule): v for v in found}
    return sorted(unique.values(), key=lambda v: (str(v.path), v.line))
