"""Run ids and logs: one log per run, never merged, never lost, whatever the scenario's name.

Real `pvfh-orchestrate` processes: two launched together with one ``--run-id`` into one
``--out`` give one whole log of one run, the other refused (its log is created
exclusively, so the check cannot race); a scenario name of 60 characters keeps each
run's seed and time in its id (``--runs 3``: three logs); a name of any characters is
accepted, its id made of key-safe characters.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from pvfh_swarm.config.loader import read_scenario_text
from pvfh_swarm.orchestrator.log.format import read_run_log
from pvfh_swarm.orchestrator.runs import make_run_id
from pvfh_swarm.protocol import keys

pytestmark = pytest.mark.usefixtures("no_leftover_processes")

ORCHESTRATE = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--inproc"]


def _scenario(folder: Path, name: str) -> Path:
    text, _ = read_scenario_text("sim1")
    path = folder / "named.toml"
    path.write_text(re.sub(r"^name = .*$", f'name = "{name}"', text, count=1, flags=re.M), encoding="utf-8")
    return path


@pytest.mark.timeout(300)
def test_two_runs_of_one_id_into_one_out_give_one_whole_log_and_one_refusal(tmp_path: Path) -> None:
    for attempt in range(5):  # the race was lost 3 times in 5
        out = tmp_path / f"out{attempt}"
        argv = [*ORCHESTRATE, "--run-id", "same", "--out", str(out), "--max-steps", "30", "--policy", "pvfh"]
        procs = [
            subprocess.Popen([*argv, "--seed", str(seed)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for seed in (1, 2)
        ]
        done = [(p, *p.communicate(timeout=120)) for p in procs]
        codes = sorted(p.returncode for p, _, _ in done)
        assert codes[0] == 0 and codes[1] in (1, 2), [(p.returncode, err) for p, _, err in done]
        ran = next(i for i, (p, _, _) in enumerate(done) if p.returncode == 0)
        refused = done[1 - ran]
        assert "same.mcap exists" in refused[1] + refused[2], refused[1:]
        assert sorted(p.name for p in out.iterdir()) == ["same.mcap"]
        log = read_run_log(out / "same.mcap")
        assert log.config.seed == (1, 2)[ran]  # the log is the run that ran, whole
        assert log.result is not None and log.result.steps_run == 30


@pytest.mark.parametrize("name", ["n" * 60, "ロボット/á b", "a" * 200 + "-x"])
def test_any_scenario_name_keeps_seed_and_time_in_the_run_id(tmp_path: Path, name: str) -> None:
    ids = {make_run_id(name, "pvfh", seed, f"2026010{seed}T000000000") for seed in (1, 2, 3)}
    assert len(ids) == 3
    for rid in ids:
        assert keys.check_run_id(rid) == rid and re.search(r"-s[123]-2026010[123]T000000000$", rid)
    scenario = _scenario(tmp_path, name)
    out = tmp_path / "out"
    argv = [*ORCHESTRATE, "--scenario", str(scenario), "--runs", "3", "--max-steps", "5", "--out", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    logs = sorted(out.glob("*.mcap"))
    assert len(logs) == 3
    assert sorted(read_run_log(p).config.seed for p in logs) == [1, 2, 3]
    assert all(read_run_log(p).config.run_id == p.stem for p in logs)


@pytest.mark.timeout(300)
def test_a_run_id_that_starts_with_a_dash_reaches_every_process_as_itself(tmp_path: Path) -> None:
    """'--run-id=-dash': each process is given it as '--run-id=ID' (as '--run-id', ID the agents' argparse took
    it for a flag, so none joined: FAILED after 60 s). (A scenario named "", which made such ids too, is refused.)"""
    argv = ["--run-id=-dash"]
    out = tmp_path / "out"
    command = [*ORCHESTRATE[:-1], *argv, "--robots", "2", "--sites", "2", "--max-steps", "2", "--out", str(out)]
    done = subprocess.run([*command, "--no-progress"], capture_output=True, text=True, timeout=200, check=False)
    assert done.returncode == 0, (done.stdout, done.stderr[-2000:])
    (log,) = out.glob("*.mcap")
    assert log.stem.startswith("-") and read_run_log(log).result.steps_run == 2  # type: ignore[union-attr]
