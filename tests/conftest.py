"""Shared fixtures: no test may leave a process behind; the example policy plugin is installed."""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import re
import subprocess
import sys
from collections.abc import Callable, Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest

from pvfh_swarm.config.record import RunConfig

EXAMPLE_PLUGIN = Path(__file__).resolve().parents[1] / "examples" / "policy-plugin"
"""The example policy plugin (`wallfollow`), which the tests run like any policy."""
EXAMPLE_DIST = "pvfh-wallfollow"
EXAMPLES = ((EXAMPLE_PLUGIN, EXAMPLE_DIST), (EXAMPLE_PLUGIN.parent / "share-contacts", "pvfh-sharecontacts"))
"""Every example plugin the tests install and run: the wall follower, and `sharecontacts` (it talks)."""


def _example_installed(plugin: Path = EXAMPLE_PLUGIN, dist: str = EXAMPLE_DIST) -> bool:
    """Whether this environment has an example plugin installed, editable, from this checkout."""
    try:
        direct_url = metadata.distribution(dist).read_text("direct_url.json")
    except metadata.PackageNotFoundError:
        return False
    info = json.loads(direct_url or "{}")
    return bool(info.get("dir_info", {}).get("editable")) and info.get("url") == plugin.as_uri()


_INSTALLED_HERE: list[str] = []
"""The example distributions `pytest_configure` installed: `pytest_unconfigure` uninstalls them again."""


def pytest_configure(config: pytest.Config) -> None:
    """Install examples/policy-plugin into the test environment, editable, unless it is there already.

    Before collection, so that the policy contract tests parametrise over it. Offline: no
    dependencies and no build isolation (setuptools comes with the test extra). Installed
    here, it is uninstalled at the end of the session (`pytest_unconfigure`): the suite leaves
    the environment's packages as it found them.
    """
    if hasattr(config, "workerinput"):
        return  # a pytest-xdist worker: the controller installs and uninstalls
    for plugin, dist in EXAMPLES:
        _install_example(plugin, dist)


def _install_example(plugin: Path, dist: str) -> None:
    if _example_installed(plugin, dist):
        return
    argv = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "-e"]
    done = subprocess.run([*argv, str(plugin)], capture_output=True, text=True, timeout=300, check=False)
    if done.returncode != 0:
        raise pytest.UsageError(f"cannot install {plugin} into the test environment:\n{done.stderr[-3000:]}")
    # This interpreter read its .pth files when it started: put the new one's paths on
    # sys.path the way `site` would have (later processes read it themselves).
    for file in metadata.distribution(dist).files or ():
        if file.suffix == ".pth":
            for line in Path(str(file.locate())).read_text().splitlines():
                if line.strip() and not line.startswith(("#", "import")) and line not in sys.path:
                    sys.path.append(line.strip())
    importlib.invalidate_caches()
    assert _example_installed(plugin, dist), f"could not install {plugin}"
    _INSTALLED_HERE.append(dist)


def pytest_unconfigure(config: pytest.Config) -> None:
    """Uninstall the example plugins this session installed."""
    del config
    while _INSTALLED_HERE:
        dist = _INSTALLED_HERE.pop()
        argv = [sys.executable, "-m", "pip", "uninstall", "-q", "-y", dist]
        done = subprocess.run(argv, capture_output=True, text=True, timeout=300, check=False)
        if done.returncode != 0:
            sys.stderr.write(f"could not uninstall {dist} after the tests:\n{done.stderr[-3000:]}\n")


def child_pids() -> set[int]:
    """Live (non-zombie) processes whose parent is this test process."""
    me = os.getpid()
    out = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid ...: comm may contain spaces, so split after the last ')'.
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z" and int(fields[1]) == me:
            out.add(int(entry.name))
    return out


@pytest.fixture
def no_leftover_processes() -> Iterator[None]:
    """Fail the test if it leaves a child process running (and kill it)."""
    before = child_pids()
    yield
    left = child_pids() - before
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, 9)
    assert not left, f"processes left behind: {sorted(left)}"


@pytest.fixture
def make_config(request: pytest.FixtureRequest) -> Callable[..., RunConfig]:
    """The tests' one builder of run records: `RunConfig.from_scenario` with a run id from the test's name.

    `make_config("sim2", policy="vfh", robots=3, max_steps=20, overrides=[...], run_id="x")`.
    """
    default_id = "t-" + re.sub(r"[^A-Za-z0-9_-]+", "_", request.node.name)[-60:]

    def make(scenario: str = "sim2", **kw: Any) -> RunConfig:
        kw.setdefault("run_id", default_id)
        return RunConfig.from_scenario(scenario, **kw)

    return make
