"""mypy over the pvfh_swarm namespace, whose parts live in top-level folders (setuptools package-dir).

mypy does not run import hooks, so it cannot see through the editable install's
finder. This builds a tree of symlinks under build/typecheck that has the
installed layout (read from pyproject's package-dir), runs mypy on it, and
prints every path as the file in the repository.
"""

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TREE = ROOT / "build" / "typecheck"


def main() -> int:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    package_dir: dict[str, str] = config["tool"]["setuptools"]["package-dir"]
    shutil.rmtree(TREE, ignore_errors=True)
    back: dict[str, str] = {}
    for package, folder in sorted(package_dir.items()):
        target = TREE.joinpath(*package.split("."))
        back[str(target.relative_to(ROOT)) + "/"] = folder.rstrip("/") + "/"
        if "." not in package:
            # The root package gets a real folder (its parts are linked into it), its files and
            # subpackages linked one by one.
            target.mkdir(parents=True)
            for item in (ROOT / folder).iterdir():
                if item.suffix in (".py", ".pyi", ".typed"):
                    (target / item.name).symlink_to(item)
                elif (item / "__init__.py").is_file():  # a subpackage kept in the root folder (pvfh_swarm.env)
                    (target / item.name).symlink_to(item, target_is_directory=True)
        else:
            target.symlink_to(ROOT / folder, target_is_directory=True)
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "-p", "pvfh_swarm", *sys.argv[1:]],
        cwd=ROOT,
        env={**__import__("os").environ, "MYPYPATH": str(TREE)},
        capture_output=True,
        text=True,
    )
    for stream, out in ((proc.stdout, sys.stdout), (proc.stderr, sys.stderr)):
        for prefix in sorted(back, key=len, reverse=True):
            stream = stream.replace(prefix, back[prefix])
        out.write(stream)
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
