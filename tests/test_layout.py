"""The code stays readable by concept (issue 10): no module over 450 lines, no function over 60,
and the packages import one way: protocol <- config <- world, agent <- orchestrator <- analysis
<- experiments, with analysis reading logs through `orchestrator.log` only (it never starts a run).

Every installed source folder is held to it, so a module that grows past the
bound is split by what it is about before it lands, not after, and an import
against the layers (lazy ones inside functions included) fails here.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCE_FOLDERS = ("pvfh_swarm", "agent", "world", "orchestrator", "analysis", "experiments", "protocol", "config")
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 60


def sizes() -> tuple[dict[str, int], dict[str, int]]:
    """Lines per module and per function (decorators and docstring included) in every source folder."""
    modules: dict[str, int] = {}
    functions: dict[str, int] = {}
    for folder in SOURCE_FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            name = path.relative_to(ROOT).as_posix()
            text = path.read_text()
            modules[name] = len(text.splitlines())
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                    functions[f"{name}:{node.name}"] = (node.end_lineno or node.lineno) - first + 1
    return modules, functions


def test_no_module_over_450_lines_and_no_function_over_60() -> None:
    modules, functions = sizes()
    assert {"analysis/reading.py", "world/engine.py", "agent/node.py"} <= set(modules)
    assert {m: n for m, n in modules.items() if n > MAX_MODULE_LINES} == {}
    assert {f: n for f, n in functions.items() if n > MAX_FUNCTION_LINES} == {}


LAYER = {"protocol": 0, "config": 1, "world": 2, "agent": 2, "orchestrator": 3, "analysis": 4, "experiments": 5}
"""A package may import its own layer's modules and those of lower layers, never a higher or a sibling one."""
FACADE = "pvfh_swarm/policy.py"
"""The plugin API: it re-exports from agent, config and protocol, and no package imports it."""


def imported_modules(path: Path) -> set[str]:
    """The pvfh_swarm modules `path` imports anywhere in it (top level or inside functions)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        out |= {n for n in names if n.startswith("pvfh_swarm.")}
    return out


def imported_packages(path: Path) -> set[str]:
    """The pvfh_swarm packages `path` imports anywhere in it."""
    return {n.split(".")[1] for n in imported_modules(path) if n.count(".") >= 1}


def test_the_packages_import_one_way() -> None:
    wrong: dict[str, set[str]] = {}
    for folder, level in LAYER.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            bad = {p for p in imported_packages(path) if p == "policy" or LAYER.get(p, -1) > level}
            bad |= {p for p in imported_packages(path) if p in LAYER and p != folder and LAYER[p] == level}
            if bad:
                wrong[path.relative_to(ROOT).as_posix()] = bad
    assert wrong == {}
    runners = {
        path.relative_to(ROOT).as_posix(): mods
        for path in sorted((ROOT / "analysis").rglob("*.py"))
        if (mods := {m for m in imported_modules(path) if m.startswith("pvfh_swarm.orchestrator")})
        and not all(m.startswith("pvfh_swarm.orchestrator.log.") for m in mods)
    }
    assert runners == {}  # analysis reads logs; making them is experiments'
    assert imported_packages(ROOT / FACADE) <= {"agent", "config", "protocol"}
    assert "config" in imported_packages(ROOT / "world" / "engine.py")  # the walk reads imports at all


if __name__ == "__main__":
    mods, funcs = sizes()
    for name, n in sorted(mods.items(), key=lambda kv: -kv[1])[:5]:
        print(f"module {name}: {n} lines")
    for name, n in sorted(funcs.items(), key=lambda kv: -kv[1])[:5]:
        print(f"function {name}: {n} lines")
