"""A goal run of several hundred robots over Zenoh: the result (one entry a robot) reaches the log.

Before the run record, a result travelled as JSON in a 4096-character event detail:
with ~450 robots reaching the goal the world raised in `_finish`, and the log ended
without `run_finished`. The in-process twin is in tests/test_api.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from pvfh_swarm import read_log
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.runner import Zenoh, run

ROBOTS = 460
"""Robot processes: the size at which the old encoding lost the result."""


@pytest.mark.slow
@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(900)
def test_a_goal_run_of_460_robot_processes_logs_its_result(tmp_path: Path) -> None:
    config = RunConfig.from_scenario(
        "sec3", run_id="big-goal-z", robots=ROBOTS, overrides={"goal.y_min_m": 5.0}, step_deadline_s=30.0
    )
    result = run(config, Zenoh(join_timeout_s=600.0), tmp_path)  # 460 starts on a busy 2-core machine
    assert result.failed is None, result.failed
    assert len(result.robot_steps) > 300, len(result.robot_steps)
    logged = read_log(str(tmp_path / "big-goal-z.mcap"))
    assert logged.result == result and not logged.truncated
    ends = [m for m in logged.messages if m.topic.endswith("/world/event")]
    assert ends, "no world event logged"
