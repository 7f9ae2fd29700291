"""Layering (docs/architecture.md, "Packages"): each layer imports only the layers below it
(import-linter's contracts in .importlinter), there is no import cycle, the AFTTCS never imports
the truth model nor MAVLink, models and controllers never import pymavlink. Checked on the
source (ast, grimp) and at run time."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import SRC

PKG = "qafttc_mav"


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_modules(source: str, modname: str, is_package: bool) -> set[str]:
    """Absolute names of every module a source file imports (relative imports resolved; for
    ``from X import name`` both X and X.name are listed, since name may be a submodule)."""
    package = modname if is_package else modname.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                if node.level > 1:
                    base = base[: -(node.level - 1)]
                base = ".".join(base)
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _files(sub: str):
    files = sorted((SRC / sub).rglob("*.py"))
    assert files, sub
    return files


def _imports_of(path: Path) -> set[str]:
    return imported_modules(path.read_text(), module_name(path), path.name == "__init__.py")


def _hits(names, forbidden):
    return sorted(n for n in names for f in forbidden if n == f or n.startswith(f + "."))


def test_import_resolver_sees_relative_and_absolute_imports():
    src = ("from ..vehicle import plant\nfrom .. import mavlink\nimport qafttc_mav.vehicle.dynamics\n"
           "from . import atskf\nfrom ...x import y\nimport pymavlink.mavutil as mu\n")
    names = imported_modules(src, "qafttc_mav.afttcs.foo", is_package=False)
    assert "qafttc_mav.vehicle" in names and "qafttc_mav.vehicle.plant" in names
    assert "qafttc_mav.mavlink" in names
    assert "qafttc_mav.vehicle.dynamics" in names
    assert "qafttc_mav.afttcs.atskf" in names
    assert "pymavlink.mavutil" in names
    pkg = imported_modules("from .atskf import ATSKF\n", "qafttc_mav.afttcs", is_package=True)
    assert "qafttc_mav.afttcs.atskf" in pkg
    assert _hits(names, [f"{PKG}.vehicle", f"{PKG}.mavlink"])


@pytest.mark.parametrize("path", _files("afttcs"), ids=lambda p: p.name)
def test_afttcs_does_not_import_vehicle_or_mavlink(path):
    bad = _hits(_imports_of(path), [f"{PKG}.vehicle", f"{PKG}.mavlink", "pymavlink"])
    assert not bad, f"{path}: {bad}"


@pytest.mark.parametrize("path", _files("model"), ids=lambda p: p.name)
def test_model_does_not_import_mavlink(path):
    bad = _hits(_imports_of(path), ["pymavlink", f"{PKG}.mavlink"])
    assert not bad, f"{path}: {bad}"


def test_afttcs_and_model_closure_inside_package():
    """Follow the package-internal imports of afttcs and model transitively: nothing they reach
    imports the truth model, the MAVLink layer or pymavlink."""
    todo = [module_name(p) for p in _files("afttcs") + _files("model")]
    seen = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        base = SRC.parent / Path(*name.split("."))
        path = base / "__init__.py" if base.is_dir() else base.with_suffix(".py")
        if not path.exists():
            continue    # "from X import name" where name is not a module
        names = _imports_of(path)
        bad = _hits(names, [f"{PKG}.vehicle", f"{PKG}.mavlink", "pymavlink"])
        assert not bad, f"{name} (reached from afttcs/model): {bad}"
        todo.extend(n for n in names if n == PKG or n.startswith(PKG + "."))
    assert f"{PKG}.afttcs.controller" in seen and f"{PKG}.params" in seen


def test_runtime_import_of_controller_loads_no_truth_model():
    code = ("import sys, qafttc_mav.afttcs.controller, qafttc_mav.model.linear\n"
            "bad = [m for m in sys.modules if m.startswith(('qafttc_mav.vehicle', "
            "'qafttc_mav.mavlink', 'pymavlink'))]\n"
            "assert not bad, bad\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("path", _files("autopilot"), ids=lambda p: p.name)
def test_autopilot_logic_imports_neither_mavlink_nor_the_truth_model(path):
    """The navigator decides on the vehicle's estimate alone, apart from the wire format: it is
    tested without sockets (tests/test_navigator.py) and could run on a real autopilot."""
    bad = _hits(_imports_of(path), [f"{PKG}.vehicle", f"{PKG}.mavlink", "pymavlink"])
    assert not bad, f"{path}: {bad}"


def test_vehicle_mavlink_face_is_split_into_services():
    """One concern per module, each readable on its own page."""
    services = ["router", "params_service", "commands", "missions", "streams", "clock"]
    for name in services:
        path = SRC / "sitl" / f"{name}.py"
        assert path.exists(), path
        assert len(path.read_text().splitlines()) <= 320, f"{path} is longer than a page or two"
    assert len((SRC / "autopilot" / "navigator.py").read_text().splitlines()) <= 520


def test_the_layer_contracts_hold():
    """import-linter (the field's tool) on .importlinter: every package imports only the layers
    below it; models, controllers, autopilot, simulation and analysis never import pymavlink."""
    lint = Path(sys.executable).with_name("lint-imports")
    res = subprocess.run([str(lint), "--config", str(SRC.parents[1] / ".importlinter")],
                         capture_output=True, text=True, timeout=120, cwd=SRC.parents[1])
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert "0 broken" in res.stdout


def test_there_is_no_import_cycle():
    """No module imports, directly or through others, one that imports it (function-level
    imports included): Tarjan's strongly connected components of the import graph."""
    import grimp
    graph = grimp.build_graph(PKG)
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(m):
        index[m] = low[m] = len(index)
        stack.append(m)
        on.add(m)
        for n in graph.find_modules_directly_imported_by(m):
            if n not in index:
                visit(n)
                low[m] = min(low[m], low[n])
            elif n in on:
                low[m] = min(low[m], index[n])
        if low[m] == index[m]:
            comp = []
            while True:
                n = stack.pop()
                on.discard(n)
                comp.append(n)
                if n == m:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for m in sorted(graph.modules):
        if m not in index:
            visit(m)
    assert not cycles, cycles
