"""The code stays readable by concept: no module over 450 lines, no function over 60 (issue 10).

Every installed source folder is held to it, so a module that grows past the
bound is split by what it is about before it lands, not after.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCE_FOLDERS = ("pvfh_swarm", "agent", "world", "orchestrator", "analysis", "protocol", "config")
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


if __name__ == "__main__":
    mods, funcs = sizes()
    for name, n in sorted(mods.items(), key=lambda kv: -kv[1])[:5]:
        print(f"module {name}: {n} lines")
    for name, n in sorted(funcs.items(), key=lambda kv: -kv[1])[:5]:
        print(f"function {name}: {n} lines")
