"""`--step-period`: a run paced for a person watching it, in both runtimes (the live view's default)."""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import pytest

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.runner import InProc, Zenoh, run
from pvfh_swarm.protocol.messages import Tick

PERIOD_S = 0.05


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.parametrize("transport", ["inproc", "zenoh"])
def test_steps_come_no_faster_than_the_period(tmp_path: Path, transport: str) -> None:
    spec = RunConfig.from_scenario("sim2", run_id="paced", robots=3, max_steps=8, step_period_s=PERIOD_S)
    seen: list[tuple[int, float]] = []

    def on_tick(tick: Tick) -> None:
        seen.append((tick.step, time.perf_counter()))

    result = run(spec, InProc() if transport == "inproc" else Zenoh(), tmp_path / "p.mcap", on_tick=on_tick)
    assert result.failed is None and [step for step, _ in seen] == list(range(9))
    gaps = [b - a for (_, a), (_, b) in itertools.pairwise(seen)]
    assert min(gaps) >= PERIOD_S * 0.9, gaps  # a lower bound: pacing, not speed
    unpaced = run(spec.replace(run_id="free", step_period_s=0.0), InProc(), tmp_path / "f.mcap")
    assert (unpaced.steps_run, unpaced.final_coverage) == (result.steps_run, result.final_coverage)
