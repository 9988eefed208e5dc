"""Mutation testing of the core modules with cosmic-ray: which seeded bugs the fast tests miss.

    pip install -e '.[mutation]'
    nice -n 19 python bench/mutation.py [--module world/engine.py ...] [--list] [--keep DIR] [--json]

For each module (every one in pyproject's ``[tool.pvfh-mutation.modules]`` without
``--module``) cosmic-ray makes every mutant of its operators (a ``<`` turned ``<=``,
a ``+`` turned ``-``, a ``True`` turned ``False``, a number changed, a loop run
zero times...) and runs the module's fast test selection (the same table) on each;
a mutant is killed when that selection fails (or times out) and survives when it
passes. It prints, per module, `mutation_score_<module>: killed / (killed +
survived)` with the counts, then every survivor as a diff, so that each can be
triaged: killed by a new test, or written down in docs/TESTING.md as equivalent.

Why a copy. cosmic-ray applies a mutant by rewriting the module file in place and
restores it afterwards, so it never runs in this tree: the script copies the tree's
files (tracked and untracked, not ignored) into a scratch directory and runs there,
and the work tree stays usable while it runs (an hour for the slow modules on two
cores). The ``pvfh_swarm.*`` namespace maps onto top-level folders (setuptools
``package-dir``), and the editable install's import hook points at this tree, not
the copy: the copy gets an import tree of symlinks with the installed layout (as
.ci/typecheck.py builds for mypy), put first on ``PYTHONPATH`` (the editable hook
comes after the path entries) and ``PYTHONSAFEPATH=1`` keeps each process's
working directory off ``sys.path``, so the tests, and the commands they start,
import the mutated copy. The tests run with ``--noconftest``: tests/conftest.py would
install the example policy plugin from the copy (into this tree's environment);
its fixtures (`no_leftover_processes`, `make_config`) come from a small pytest plugin
written into the import tree (`FIXTURES_PLUGIN`), which loads the copy's conftest as
a plain module and takes only those, not its ``pytest_configure``.

The operators left out (``exclude-operators`` in the table): binary-operator
replacements by bit, shift, power, modulo and floor-division operators (all but
always crash or are killed along with the arithmetic ones, at ten times the
mutants), every replacement of ``|`` (in these modules nearly always a type
union in an annotation, which postponed annotations never evaluate),
comparisons replaced by ``is``/``is not``, and the variable inserter/replacer.

Not in CI: a module takes minutes to an hour (a mutant costs one pytest start).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Outcome:
    """One module's counts and its surviving mutants (as diffs)."""

    module: str
    killed: int = 0
    survived: int = 0
    incompetent: int = 0
    """Mutants that could not run at all (e.g. the mutant does not import): counted as killed."""
    timeouts: int = 0
    """Mutants whose tests ran past the timeout (e.g. a loop that never ends): counted as killed."""
    skipped: int = 0
    survivors: list[str] = field(default_factory=list)

    @property
    def score(self) -> float:
        """Killed (timeouts and incompetent mutants included) over every mutant run."""
        dead = self.killed + self.incompetent + self.timeouts
        total = dead + self.survived
        return dead / total if total else 1.0


def settings() -> dict[str, object]:
    """The ``[tool.pvfh-mutation]`` table of pyproject.toml."""
    table = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pvfh-mutation"]
    assert isinstance(table, dict)
    return table


def copy_tree(dest: Path) -> None:
    """Copy the tree's tracked and untracked-but-not-ignored files to `dest` (the mutants' tree)."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        check=True,
    ).stdout.decode()
    for rel in filter(None, listed.split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def import_tree(tree: Path, dest: Path) -> None:
    """Symlinks with the installed layout of `tree` under `dest` (pyproject's package-dir)."""
    package_dir = tomllib.loads((tree / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    for package, folder in sorted(package_dir.items()):
        target = dest.joinpath(*package.split("."))
        if "." not in package:
            target.mkdir(parents=True)
            for item in (tree / folder).iterdir():
                if item.suffix in (".py", ".pyi", ".typed"):
                    (target / item.name).symlink_to(item)
        else:
            target.symlink_to(tree / folder, target_is_directory=True)


FIXTURES_PLUGIN = "pvfh_mutation_fixtures"
"""The pytest plugin (a module in the import tree) that gives the selections conftest's fixtures."""


def fixtures_plugin(tree: Path, dest: Path) -> None:
    """Write `FIXTURES_PLUGIN` into `dest`: the fixtures of `tree`'s tests/conftest.py, without its hooks."""
    conftest = tree / "tests" / "conftest.py"
    (dest / f"{FIXTURES_PLUGIN}.py").write_text(
        '"""conftest\'s fixtures for the mutation runs (bench/mutation.py), not its pytest_configure."""\n'
        "import importlib.util\n"
        f"_spec = importlib.util.spec_from_file_location('_pvfh_mutation_conftest', {str(conftest)!r})\n"
        "_conftest = importlib.util.module_from_spec(_spec)\n"
        "_spec.loader.exec_module(_conftest)\n"
        "no_leftover_processes = _conftest.no_leftover_processes\n"
        "make_config = _conftest.make_config\n"
    )


def check_imports(tree: Path, imports: Path, env: dict[str, str]) -> None:
    """Fail unless a process started in the copy imports the parts from the import tree, not this tree."""
    probe = "import pvfh_swarm.config, pvfh_swarm.world; print(pvfh_swarm.config.__file__, pvfh_swarm.world.__file__)"
    got = subprocess.run([sys.executable, "-c", probe], cwd=tree, env=env, capture_output=True, text=True, check=True)
    paths = got.stdout.split()
    if not paths or not all(p.startswith(str(imports)) for p in paths):
        sys.exit(f"error: the copy imports {paths}, not its import tree {imports}")


def session_config(module: str, tests: Sequence[str], table: dict[str, object]) -> str:
    """cosmic-ray's config for one module (TOML)."""
    command = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "--noconftest"]
    command += ["-p", FIXTURES_PLUGIN, *tests]
    excluded = table.get("exclude-operators", [])
    assert isinstance(excluded, list)
    lines = [
        "[cosmic-ray]",
        f"module-path = {json.dumps(module)}",
        f"timeout = {float(table.get('timeout-s', 120.0))!r}",
        "excluded-modules = []",
        f"test-command = {json.dumps(shlex.join(command))}",  # cosmic-ray splits it with shlex
        "",
        "[cosmic-ray.distributor]",
        'name = "local"',
        "",
        "[cosmic-ray.filters.operators-filter]",
        f"exclude-operators = {json.dumps(excluded)}",
        "",
    ]
    return "\n".join(lines)


def tool(name: str) -> str:
    """A cosmic-ray command installed beside this interpreter (the venv's bin/)."""
    path = Path(sys.executable).parent / name
    if not path.exists():
        sys.exit(f"error: {name} not found beside {sys.executable}: pip install -e '.[mutation]'")
    return str(path)


def run_module(module: str, tests: Sequence[str], table: dict[str, object], tree: Path, env: dict[str, str]) -> Outcome:
    """Init, filter, check the baseline of and execute one module's session; its counts."""
    stem = module.replace("/", "_").removesuffix(".py")
    config, session = tree / f"mutation-{stem}.toml", tree / f"mutation-{stem}.sqlite"
    config.write_text(session_config(module, tests, table))

    def call(*argv: str) -> None:
        subprocess.run(list(argv), cwd=tree, env=env, check=True)

    call(tool("cosmic-ray"), "init", str(config), str(session))
    call(tool("cr-filter-operators"), str(session), str(config))
    call(tool("cr-filter-pragma"), str(session))
    call(tool("cosmic-ray"), "baseline", str(config))  # the selection must pass on the unmutated module
    call(tool("cosmic-ray"), "exec", str(config), str(session))
    dump = subprocess.run(
        [tool("cosmic-ray"), "dump", str(session)], cwd=tree, env=env, capture_output=True, text=True, check=True
    )
    return tally(module, dump.stdout)


def tally(module: str, dump: str) -> Outcome:
    """Counts and survivors from `cosmic-ray dump` (one JSON [work item, result] per line)."""
    out = Outcome(module)
    for line in dump.splitlines():
        item, result = json.loads(line)
        if result is None:
            continue
        worker, test = result.get("worker_outcome"), result.get("test_outcome")
        if worker == "skipped":
            out.skipped += 1
        elif worker == "abnormal" or test == "incompetent":
            out.incompetent += 1
        elif test == "killed" and (result.get("output") or "").strip() == "timeout":  # cosmic-ray's own word
            out.timeouts += 1
        elif test == "killed":
            out.killed += 1
        elif test == "survived":
            out.survived += 1
            where = ", ".join(f"{m['operator_name']} #{m['occurrence']}" for m in item["mutations"])
            out.survivors.append(f"# {where}\n{result.get('diff', '')}")
    return out


def report(outcomes: Sequence[Outcome], as_json: bool) -> None:
    """Print each module's score line and its survivors (or one JSON object)."""
    if as_json:
        print(json.dumps({o.module: {**o.__dict__, "score": o.score} for o in outcomes}, indent=1))
        return
    for o in outcomes:
        name = o.module.removesuffix(".py").replace("/", "_")
        print(
            f"mutation_score_{name}: {o.score:.3f} (killed {o.killed}, timeout {o.timeouts}, "
            f"incompetent {o.incompetent}, survived {o.survived}, skipped {o.skipped})"
        )
    for o in outcomes:
        for s in o.survivors:
            print(f"\n== survivor in {o.module}\n{s}")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the mutation sessions and print the scores."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--module", action="append", default=[], help="a module of the table (repeatable)")
    parser.add_argument("--list", action="store_true", help="print the modules and their test selections")
    parser.add_argument("--keep", type=Path, help="run in this directory and keep it (default: a temporary one)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    table = settings()
    modules = table["modules"]
    assert isinstance(modules, dict)
    if args.list:
        for module, tests in modules.items():
            print(f"{module}: {shlex.join(tests)}")
        return 0
    unknown = [m for m in args.module if m not in modules]
    if unknown:
        print(f"error: --module {unknown[0]} is not in [tool.pvfh-mutation.modules]", file=sys.stderr)
        return 2
    chosen = args.module or list(modules)
    scratch = args.keep or Path(tempfile.mkdtemp(prefix="pvfh-mutation-"))
    try:
        tree = scratch / "tree"
        for old in (tree, scratch / "import"):
            shutil.rmtree(old, ignore_errors=True)
        tree.mkdir(parents=True)
        copy_tree(tree)
        import_tree(tree, scratch / "import")
        fixtures_plugin(tree, scratch / "import")
        path = os.pathsep.join([str(scratch / "import"), os.environ.get("PYTHONPATH", "")])
        # PYTHONSAFEPATH: no process puts its working directory (the copy, whose pvfh_swarm/ folder
        # lacks the parts) first on sys.path, so every import goes through the import tree.
        env = {**os.environ, "PYTHONPATH": path, "PYTHONSAFEPATH": "1"}
        check_imports(tree, scratch / "import", env)
        outcomes = [run_module(m, modules[m], table, tree, env) for m in chosen]
    finally:
        if args.keep is None:
            shutil.rmtree(scratch, ignore_errors=True)
    report(outcomes, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
