"""The analyser stays readable by concept: no module over 450 lines, no function over 60 (issue 10)."""

from __future__ import annotations

import ast
from pathlib import Path

ANALYSIS = Path(__file__).resolve().parents[1] / "analysis"
MAX_MODULE_LINES = 450
MAX_FUNCTION_LINES = 60


def sizes() -> tuple[dict[str, int], dict[str, int]]:
    """Lines per module and per function (decorators and docstring included) under analysis/."""
    modules: dict[str, int] = {}
    functions: dict[str, int] = {}
    for path in sorted(ANALYSIS.glob("*.py")):
        text = path.read_text()
        modules[path.name] = len(text.splitlines())
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                functions[f"{path.name}:{node.name}"] = (node.end_lineno or node.lineno) - first + 1
    return modules, functions


def test_no_module_over_450_lines_and_no_function_over_60() -> None:
    modules, functions = sizes()
    assert "reading.py" in modules and functions
    assert {m: n for m, n in modules.items() if n > MAX_MODULE_LINES} == {}
    assert {f: n for f, n in functions.items() if n > MAX_FUNCTION_LINES} == {}


if __name__ == "__main__":
    mods, funcs = sizes()
    for name, n in sorted(mods.items(), key=lambda kv: -kv[1])[:5]:
        print(f"module {name}: {n} lines")
    for name, n in sorted(funcs.items(), key=lambda kv: -kv[1])[:5]:
        print(f"function {name}: {n} lines")
