"""Every shell command in README.md and docs/*.md is run here, from a temporary folder, or says why not.

Each command line of each ```bash / ```sh block (continuation lines joined, comments dropped) must
match one entry of `COMMANDS`: either `RUN` (the line is run as written, with bash, in a temporary
folder, in the order the page gives, and must exit 0), or the reason it cannot run here (another
machine, a root shell, a server that runs until stopped, a package index, minutes of CPU), naming
the test that covers it where one does. A command added to the docs without an entry fails
`test_every_documented_command_is_run_or_says_why_not`.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
RUN = "run"

REMOTE = "needs other machines on a network (a base station, boards, BASE/ROVER addresses)"
SERVES = "serves until stopped (a Foxglove server, a router, a scheduler)"
INDEX = "installs into the environment from a package index or a checkout (the tests' environment is fixed)"
SLOW = "minutes of CPU on a 2-core machine"

COMMANDS: list[tuple[str, str, str]] = [
    # (page, regex matched at the start of the command line, RUN or why not)
    ("README.md", r"python3 -m venv \.venv .*pip install -e \. ", ".ci/wheel and .ci/run set up fresh venvs like it"),
    ("README.md", r"python3 -m venv \.venv .*\.ci/check", "the suite itself (.ci/run runs it)"),
    ("README.md", r"pvfh-orchestrate --inproc --scenario sim1 --policy pvfh --runs 10 --seed 1$", RUN),
    ("README.md", r"pvfh-orchestrate --scenario sec3 --policy stress$", RUN),
    ("README.md", r"pvfh-orchestrate --robots 10 --policy pvfh --kill 3@20 --kill 7@60$", RUN),
    ("README.md", r"pvfh-orchestrate --robots 10 --policy-map 0-4=pvfh,5-9=stress$", RUN),
    ("README.md", r"pvfh-orchestrate --inproc --policy sharecontacts --set comms\.range_m=3\.0$", RUN),
    ("README.md", r"pvfh-experiment sweep examples/share-contacts/sweep\.toml", f"{SLOW}: 240 runs (docs/RESULTS.md)"),
    ("README.md", r"pvfh-orchestrate --sites 3 --robots 150", f"{SLOW}: 150 robot processes (tests/test_sites.py)"),
    ("README.md", r"pvfh-orchestrate .* --view", f"{SERVES}: it waits for a client (tests/test_view.py)"),
    ("README.md", r"pvfh-view runs/<run-id>", f"{SERVES}; a placeholder run id (tests/test_view.py)"),
    ("README.md", r"pvfh-orchestrate --scenario my_map\.toml", "a map of the reader's own (docs/SCENARIOS.md)"),
    ("README.md", r"pvfh-analyze runs/ --out report/ --parquet$", RUN),
    ("README.md", r"pvfh-experiment sweep trap --out", f"{SLOW}: 8000 runs (tests/test_sweep_trap.py)"),
    ("docs/CALIBRATION.md", r"python -m pvfh_swarm\.experiments\.calibrate", f"{SLOW}: 100 seeds a grid point"),
    ("docs/DEPLOY.md", r"pvfh-world --run-id field1", f"{REMOTE}; {SERVES}"),
    ("docs/DEPLOY.md", r"pvfh-orchestrate --robots 6 --external-agents 4", f"{REMOTE}; a placeholder '...'"),
    ("docs/DEPLOY.md", r"pvfh-agent --id 3", REMOTE),
    ("docs/DEPLOY.md", r"pvfh-orchestrate --robots 100 --external-agents 100", REMOTE),
    ("docs/DEPLOY.md", r"pvfh-router --name rover1", f"{REMOTE}; {SERVES}"),
    ("docs/DEPLOY.md", r"ZENOH_RUNTIME=", f"{REMOTE}; a placeholder '...'"),
    ("docs/DEPLOY.md", r"sudo ", "needs root (tests/test_netns.py, skipped elsewhere)"),
    ("docs/DEPLOY.md", r"dask (scheduler|worker)", SERVES),
    ("docs/DEPLOY.md", r"pvfh-experiment sweep trap --out /data/trap", f"{REMOTE}: a Dask cluster"),
    ("docs/DEPLOY.md", r"\. /shared/|pvfh-experiment sweep trap --out \"?/shared", "a SLURM job script"),
    ("docs/DEPLOY.md", r"array=\$\(sbatch|sbatch ", "needs SLURM"),
    ("docs/EXPERIMENTS.md", r"pvfh-experiment sweep trap --out /tmp/trap", f"{SLOW}: 8000 runs"),
    ("docs/EXPERIMENTS.md", r"pvfh-experiment sweep trap --dry-run \| head$", RUN),
    ("docs/EXPERIMENTS.md", r"pvfh-experiment sweep my\.toml", "a spec of the reader's own and a placeholder DIR"),
    ("docs/EXPERIMENTS.md", r"pvfh-experiment paper --runs 10", f"{SLOW} (.ci/wheel runs paper --runs 1 --inproc)"),
    ("docs/EXPERIMENTS.md", r"dask (scheduler|worker)", f"{SERVES} (tests/test_sweep_dask.py runs a local cluster)"),
    ("docs/FOXGLOVE.md", r"pip install 'pvfh-swarm\[view\]'", INDEX),
    ("docs/FOXGLOVE.md", r"pvfh-orchestrate .* --view", f"{SERVES} (tests/test_view.py)"),
    ("docs/FOXGLOVE.md", r"pvfh-view ", f"{SERVES}; placeholders (tests/test_view.py)"),
    ("docs/PLUGINS.md", r"pip install -e examples/policy-plugin", f"{INDEX}; tests/conftest.py installs it"),
    ("docs/PLUGINS.md", r"pvfh-orchestrate --policy wallfollow --robots 10$", RUN),
    ("docs/PLUGINS.md", r"pvfh-orchestrate --policy wallfollow --inproc$", RUN),
    ("docs/PLUGINS.md", r"pvfh-orchestrate --policy wallfollow --set wallfollow\.follow_steps=5$", RUN),
    ("docs/PLUGINS.md", r"pvfh-agent --id 3 --connect tcp/192\.168", REMOTE),
    ("docs/PLUGINS.md", r"pvfh-analyze runs/$", RUN),
    ("docs/PLUGINS.md", r"pip install -e my-turn-policy/", "tests/test_plugins.py builds it from this page"),
    ("docs/PLUGINS.md", r"pvfh-orchestrate --policy turn", "tests/test_plugins.py runs it once built"),
    ("docs/PLUGINS.md", r"pip install -e examples/share-contacts", f"{INDEX}; tests/conftest.py installs it"),
    ("docs/RESULTS.md", r"pip install -e examples/share-contacts", f"{INDEX}; tests/conftest.py installs it"),
    ("docs/RESULTS.md", r"pvfh-experiment sweep examples/share-contacts/sweep\.toml", f"{SLOW}: 240 runs"),
    ("docs/PLUGINS.md", r"pvfh-orchestrate --policy sharecontacts --set comms\.range_m=3\.0 --inproc$", RUN),
    ("docs/PLUGINS.md", r"pvfh-experiment sweep examples/share-contacts/sweep\.toml", f"{SLOW}: 240 runs"),
    ("docs/PLUGINS.md", r"pytest examples/share-contacts/tests", "the suite runs them (pyproject's testpaths)"),
    ("docs/RESULTS.md", r"pvfh-experiment paper --runs 10", SLOW),
    ("docs/RESULTS.md", r"pvfh-experiment sweep trap --out", f"{SLOW}: 8000 runs"),
    ("docs/RL.md", r"pip install -e ", INDEX),
    ("docs/RL.md", r"python examples/learned-policy/train\.py", "needs the checkout's examples/ (tests/test_rl.py)"),
    (
        "docs/RL.md",
        r"pvfh-orchestrate --policy learned",
        "needs the learned plugin (tests/test_rl.py)",
    ),
]


def documented_commands() -> list[tuple[str, str]]:
    """(page, command line) for every command of every shell block, in page order."""
    out = []
    for page in PAGES:
        text = page.read_text()
        for block in re.findall(r"^```(?:bash|sh)\n(.*?)^```", text, re.S | re.M):
            for line in block.replace("\\\n", " ").splitlines():
                command = re.sub(r"(^|\s+)#.*$", "", line).strip()  # comments, #SBATCH directives, #!
                if command:
                    out.append((str(page.relative_to(ROOT)), re.sub(r"\s+", " ", command)))
    return out


def entry(page: str, command: str) -> str | None:
    """RUN, the reason, or None if no entry of `COMMANDS` matches."""
    for p, pattern, what in COMMANDS:
        if p == page and re.match(pattern, command):
            return what
    return None


def test_every_documented_command_is_run_or_says_why_not() -> None:
    missing = [(p, c) for p, c in documented_commands() if entry(p, c) is None]
    assert not missing, "commands in the docs with no entry in COMMANDS:\n" + "\n".join(f"{p}: {c}" for p, c in missing)
    used = {(p, pattern) for p, pattern, _ in COMMANDS}
    matched = {(p, pat) for p, c in documented_commands() for pp, pat, _ in COMMANDS if pp == p and re.match(pat, c)}
    assert used == matched, f"entries that match no documented command: {sorted(used - matched)}"


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(900)
def test_the_runnable_documented_commands_run_as_written(tmp_path: Path) -> None:
    """The RUN commands, each page's in its order, from one temporary folder per page: each exits 0."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    package_analysis = sorted(p.name for p in (ROOT / "analysis").iterdir())
    ran = 0
    for page in sorted({p for p, _ in documented_commands()}):
        folder = tmp_path / page.replace("/", "_")
        folder.mkdir()
        for p, command in documented_commands():
            if p != page or entry(p, command) != RUN:
                continue
            done = subprocess.run(
                ["bash", "-c", command], cwd=folder, env=env, capture_output=True, text=True, timeout=600, check=False
            )
            assert done.returncode == 0 and "Traceback" not in done.stderr, f"{page}: {command}\n{done.stderr[-3000:]}"
            if "| head" in command:  # the pipe's status is head's: what came out shows the command ran
                assert len(done.stdout.splitlines()) == 10 and "error:" not in done.stderr, (command, done.stderr)
            ran += 1
    assert ran == sum(what == RUN for _, _, what in COMMANDS)
    assert (tmp_path / "README.md" / "report" / "table.md").is_file()  # README's analysis went to report/ ...
    assert sorted(p.name for p in (ROOT / "analysis").iterdir()) == package_analysis  # ... not into the package
