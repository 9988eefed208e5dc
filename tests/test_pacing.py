"""`--step-period`: a run paced for a person watching it, in both runtimes (the live view's default)."""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import pytest

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.runner import InProc, Zenoh, run
from pvfh_swarm.protocol.messages import Tick

PERIOD_S = 0.2
"""Long enough that a tick's arrival delay on a loaded 2-core machine (a soak saw 0.1 s at load 82) stays
under the one period of delay the bound below allows."""


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.parametrize("transport", ["inproc", "zenoh"])
def test_steps_come_no_faster_than_the_period(tmp_path: Path, transport: str) -> None:
    spec = RunConfig.from_scenario("sim2", run_id="paced", robots=3, max_steps=8, step_period_s=PERIOD_S)
    seen: list[tuple[int, float]] = []

    def on_tick(tick: Tick) -> None:
        seen.append((tick.step, time.perf_counter()))

    result = run(spec, InProc() if transport == "inproc" else Zenoh(), tmp_path / "p.mcap", on_tick=on_tick)
    assert result.failed is None and [step for step, _ in seen] == list(range(9))
    # A lower bound (pacing, not speed), seen where the ticks arrive: the world spaces its
    # steps a period apart, but a tick may reach us late and the next one on time, so a single
    # gap may be short by up to that delay. Allowing any tick one period of delay: ticks i < j
    # arrive at least (j - i - 1) periods apart (a loaded 2-core machine delays some by 0.1 s).
    times = [t for _, t in seen]
    for (i, ti), (j, tj) in itertools.combinations(enumerate(times), 2):
        assert tj - ti >= (j - i - 1) * PERIOD_S, (i, j, [round(b - a, 4) for a, b in itertools.pairwise(times)])
    assert times[-1] - times[0] >= 7 * PERIOD_S  # 8 steps: unpaced, they take a few ms
    unpaced = run(spec.replace(run_id="free", step_period_s=0.0), InProc(), tmp_path / "f.mcap")
    assert (unpaced.steps_run, unpaced.final_coverage) == (result.steps_run, result.final_coverage)
