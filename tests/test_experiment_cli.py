"""`pvfh-experiment` through the shared command runner: exit 1 when a job failed, one `error:` line and exit 2.

Each case runs the command as a real process. A job that fails (here: its policy, a
plugin installed for this test, raises in its first step, so its robot is lost) makes
the whole command exit 1 with one line saying how many failed, after the other jobs
ran and every log was analysed; bad input (an unknown flag, a value out of range, no command, no spec, a
spec that does not parse) is one `error:` line, exit 2, and no folder made.
Interruption (SIGINT: exit 130 and a message) is tests/test_sweep_signals.py's.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_plugins import _install

pytestmark = pytest.mark.usefixtures("no_leftover_processes")

CLI = [sys.executable, "-m", "pvfh_swarm.experiments.cli"]
RAISER = {
    "pvfh_raiser_plugin/__init__.py": """
        from typing import ClassVar

        from pvfh_swarm.policy import PolicyBase


        class Raiser(PolicyBase):
            name: ClassVar[str] = "raiser"

            def __init__(self, walk, config):
                super().__init__(walk)

            def decide(self, state, contact, rng):
                raise RuntimeError("the raiser plugin raises on purpose")
        """,
}
SPEC = """
name = "fails"
runs = 1
inproc = true
scenarios = ["sim1"]
policies = ["raiser", "stress"]
max_steps = 8
"""


def _run(*args: str, env: dict[str, str] | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=300, check=False)


def test_a_sweep_with_a_failed_job_runs_the_others_then_exits_1(tmp_path: Path) -> None:
    site = _install(tmp_path, "pvfh-raiser-plugin", RAISER, {"raiser": "pvfh_raiser_plugin:Raiser"})
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")])))
    spec = tmp_path / "fails.toml"
    spec.write_text(SPEC, encoding="utf-8")
    out = tmp_path / "out"
    done = _run("sweep", str(spec), "--out", str(out), "--jobs", "1", "--no-figures", env=env)
    assert done.returncode == 1, (done.returncode, done.stdout[-2000:], done.stderr[-2000:])
    assert done.stderr.strip().splitlines()[-1] == "error: 1 of 2 jobs failed (their lines above say why)"
    lines = done.stdout.splitlines()
    assert any("sim1-raiser-base-cap8-s1" in line and "FAILED (every robot was lost)" in line for line in lines)
    assert any("sim1-stress-base-cap8-s1" in line and "FAILED" not in line for line in lines), lines
    assert (out / "REPORT.md").is_file()  # both jobs are analysed, the failed one as failed
    # A run that failed on its own terms (its robot lost) is its job's result: kept, not run again.
    assert sorted(p.name for p in (out / "logs").iterdir()) == [
        "sim1-raiser-base-cap8-s1.mcap",
        "sim1-stress-base-cap8-s1.mcap",
    ]
    again = _run("sweep", str(spec), "--out", str(out), "--jobs", "1", "--no-figures", env=env)
    assert again.returncode == 0, again.stderr  # nothing ran now, so nothing failed now
    assert "skipping 2 of 2 jobs" in again.stdout


def test_a_spec_or_out_path_not_utf8_is_refused_before_any_job_runs(tmp_path: Path) -> None:
    """Bytes the locale cannot decode (0xff) in SPEC or --out: refused naming it, no job run, nothing made (the
    spec's job used to run, then its path broke the analysis; --out's job failed, then 'no log of this spec')."""
    spec, odd_spec, odd_out = tmp_path / "s.toml", tmp_path / "s\udcff.toml", tmp_path / "o\udcff"
    for path in (spec, odd_spec):
        path.write_text(SPEC.replace('"raiser", ', ""), encoding="utf-8")
    for args, named in (
        ([str(odd_spec), "--out", str(tmp_path / "out")], f"{str(odd_spec)!r}: not UTF-8"),
        ([str(spec), "--out", str(odd_out)], f"--out {str(odd_out)!r}: not UTF-8"),
    ):
        done = _run("sweep", *args, "--no-figures", cwd=tmp_path)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1 and named in lines[0], done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([spec.name, odd_spec.name])


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["sweep", "trap", "--bogus"], "--bogus"),
        (["sweep", "trap", "--jobs", "0"], "--jobs"),
        (["paper", "--runs", "x"], "--runs"),
        ([], "a command is needed"),
        (["sweep"], "SPEC"),
        (["nosuch"], "nosuch"),
        (["sweep", "/no/such/spec.toml"], "/no/such/spec.toml"),
        (["sweep", "SPECFILE"], "runs"),
        (["sweep", "trap", "--executor", "foo"], "--executor"),
        (["sweep", "trap", "--shard", "3/2"], "--shard"),
    ],
)
def test_bad_input_is_one_error_line_exit_2_and_nothing_made(tmp_path: Path, args: list[str], named: str) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nruns = "ten"\nscenarios = ["sim1"]\npolicies = ["stress"]\n', encoding="utf-8")
    args = [str(bad) if a == "SPECFILE" else a for a in args]
    out = tmp_path / "out"
    done = _run(*args, *(["--out", str(out)] if len(args) > 1 and args[0] in ("sweep", "paper") else []), cwd=tmp_path)
    assert done.returncode == 2, (done.returncode, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert named in lines[0]
    assert "Traceback" not in done.stderr and "╭" not in done.stderr
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]
