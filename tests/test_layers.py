"""The import graph of ``rfbump`` follows its layers: no package imports upward.

Read with the standard library's :mod:`ast` (nothing is imported, so the test
sees imports inside functions too, which is where lazy imports hide). The
layers, bottom to top, are those of ``docs/design/architecture.md``; a package
may import its own layer and any layer below it, never one above.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

SRC = pathlib.Path(__file__).resolve().parents[1] / "src" / "rfbump"

#: Bottom to top. Modules at the package root count as packages of their own.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("units", "errors", "jit", "paper"),  # foundations: no rfbump import but each other
    ("physics", "radio", "protocol"),  # models of the paper's world, pure
    ("ivu",),  # the controller, its sensors and estimators, pure
    ("planner",),  # site planning (marker placement reads the IVU's parameters)
    ("sim",),  # the simulator, the site generator, the survey, evaluation
    ("scenarios",),  # the shipped scenario files and their loader
    ("report", "sumo"),  # reports, run outputs and the SUMO co-simulation
    ("backends",),  # the outside world: radios, CAN, GNSS
    ("agents", "rsu", "hil"),  # the runtime: both agents, the RSU's logic, the HIL rig
    ("server",),  # the management server
    ("cli", "__main__"),  # the command line
)

#: Pure packages (DESIGN.md): no I/O library, imported anywhere in them.
PURE = ("physics", "radio", "protocol", "ivu", "sim")
IO_LIBRARIES = frozenset(
    {"can", "libsumo", "traci", "sumolib", "fastapi", "sqlalchemy", "socket", "serial",
     "uvicorn", "httpx", "requests", "gps", "pynmea2", "paho", "starlette"}
)  # fmt: skip

#: Upward imports tolerated, each a (file, imported module) pair: none today
#: (the last three went with issue 24's layout work). A new one fails the test.
KNOWN_UPWARD_IMPORTS: frozenset[tuple[str, str]] = frozenset()


def _rank() -> dict[str, int]:
    return {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


def _package_of(path: pathlib.Path) -> str:
    return path.relative_to(SRC).parts[0].removesuffix(".py")


def _imports(path: pathlib.Path) -> list[str]:
    """Every module ``path`` imports, absolute (relative imports resolved)."""
    rel = path.relative_to(SRC).with_suffix("").parts
    here = ("rfbump", *rel) if rel[-1] != "__init__" else ("rfbump", *rel[:-1])
    out: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + (rel[-1] == "__init__")]
                module = ".".join((*base, node.module) if node.module else base)
            else:
                module = node.module or ""
            out.append(module)
            if module == "rfbump":  # `from rfbump import paper`
                out.extend(f"rfbump.{a.name}" for a in node.names)
    return out


def _files() -> list[pathlib.Path]:
    return sorted(p for p in SRC.rglob("*.py") if "__pycache__" not in p.parts)


def test_every_package_has_a_layer() -> None:
    rank = _rank()
    packages = {_package_of(p) for p in _files()} - {"__init__"}
    assert packages <= set(rank), f"give these a layer in LAYERS: {sorted(packages - set(rank))}"


def _upward() -> set[tuple[str, str]]:
    rank = _rank()
    found: set[tuple[str, str]] = set()
    for path in _files():
        src = _package_of(path)
        if src == "__init__":
            continue
        for module in _imports(path):
            parts = module.split(".")
            if parts[0] != "rfbump" or len(parts) < 2 or parts[1] == src:
                continue
            if rank[parts[1]] > rank[src]:
                found.add((str(path.relative_to(SRC)), module))
    return found


def test_no_upward_import() -> None:
    new = _upward() - KNOWN_UPWARD_IMPORTS
    assert not new, "imports from a higher layer:\n" + "\n".join(
        f"  {f} imports {m}" for f, m in sorted(new)
    )


def test_known_exceptions_still_exist() -> None:
    """An exception that was fixed leaves the list (so the list stays true)."""
    gone = KNOWN_UPWARD_IMPORTS - _upward()
    assert not gone, f"fixed, remove from KNOWN_UPWARD_IMPORTS: {sorted(gone)}"


@pytest.mark.parametrize("package", PURE)
def test_pure_packages_import_no_io_library(package: str) -> None:
    bad = [
        (str(p.relative_to(SRC)), m)
        for p in _files()
        if _package_of(p) == package
        for m in _imports(p)
        if m.split(".")[0] in IO_LIBRARIES
    ]
    assert not bad, bad


def test_the_checker_sees_an_upward_import(tmp_path: pathlib.Path) -> None:
    """The parser finds lazy, relative and ``from rfbump import`` forms."""
    global SRC
    pkg = tmp_path / "rfbump" / "physics"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    lines = (
        "def f():",
        "    from rfbump import cli",
        "    from ..sim import engine",
        "import rfbump.ivu",
    )
    (pkg / "x.py").write_text("\n".join(lines) + "\n")
    saved, SRC = SRC, tmp_path / "rfbump"
    try:
        assert set(_imports(pkg / "x.py")) >= {"rfbump.cli", "rfbump.sim", "rfbump.ivu"}
    finally:
        SRC = saved
