"""The Python API as docs/API.md shows it, run as written, and the run record's guarantees."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

import pvfh_swarm
from pvfh_swarm.config.faults import FaultPlan, KillPlan
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.record import RunConfig, decode_json, decode_msgpack, scenario_of
from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.orchestrator.runner import InProc, LogExists, run

DOC = Path(__file__).resolve().parents[1] / "docs" / "API.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(300)
@pytest.mark.parametrize("index", range(len(python_blocks())))
def test_every_python_block_of_the_api_doc_runs_as_written(
    index: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    block = python_blocks()[index]
    monkeypatch.chdir(tmp_path)
    if index == 0:  # the first run writes the log the read_log block reads
        pass
    elif "read_log" in block:
        run(RunConfig.from_scenario("sim2", robots=3, seed=2, max_steps=20), log="runs")
    namespace: dict[str, object] = {}
    exec(compile(block, f"{DOC.name}[{index}]", "exec"), namespace)  # the doc's own text
    if "result" in namespace:
        result = namespace["result"]
        assert isinstance(result, pvfh_swarm.RunResult) and result.failed is None
        assert result.log is not None and Path(result.log).is_file()
    if "runs" in namespace and not isinstance(namespace["runs"], str):
        assert namespace["runs"].num_rows > 0  # type: ignore[attr-defined]


def test_the_package_exports_the_api_lazily() -> None:
    assert pvfh_swarm.RunConfig is RunConfig and pvfh_swarm.run is run
    with pytest.raises(AttributeError):
        pvfh_swarm.no_such_name  # noqa: B018


def test_a_record_is_checked_when_made_and_when_read() -> None:
    config = RunConfig.from_scenario("sim2", robots=4, seed=2**64 - 1, overrides={"walk.sigma_r_m": 6.0})
    assert decode_json(config.to_json()) == config == decode_msgpack(config.to_msgpack())
    assert scenario_of(config).walk.sigma_r_m == 6.0 and scenario_of(config).robots == 4
    assert config.override_texts == ("walk.sigma_r_m=6.0",)
    for bad, fragment in [
        ({"seed": 2**64}, "--seed"),
        ({"robots": 0}, "--robots"),
        ({"max_steps": 0}, "--max-steps"),
        ({"step_deadline_s": float("nan")}, "--step-deadline"),
        ({"overrides": ["pvfh.sectors=0"]}, "sectors"),
        ({"overrides": ["x" * 5000 + "=1"]}, "at most 4096"),
        ({"run_id": "a/b"}, "run id"),
        ({"policy": "nope"}, "nope"),
        ({"faults": FaultPlan(kills=(KillPlan(9, 3),)), "robots": 3}, "no robot 9"),
    ]:
        with pytest.raises(ValueError, match=re.escape(fragment)):
            RunConfig.from_scenario("sim2", **bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="run record"):
        decode_json(msgspec.json.encode({**msgspec.to_builtins(config), "robots": 0}))
    with pytest.raises(ConfigError, match="run record"):
        config.replace(step_deadline_s=0.0)


def test_the_runner_never_overwrites_a_log(tmp_path: Path) -> None:
    config = RunConfig.from_scenario("sim2", run_id="once", robots=2, max_steps=3)
    first = run(config, InProc(), tmp_path)
    size = os.path.getsize(tmp_path / "once.mcap")
    with pytest.raises(LogExists, match=r"once\.mcap exists"):
        run(config, InProc(), tmp_path)
    assert os.path.getsize(tmp_path / "once.mcap") == size and not read_log(tmp_path / "once.mcap").truncated
    again = run(config, InProc(), tmp_path, overwrite=True)
    assert again == first


def test_a_600_robot_goal_run_finishes_with_its_result_in_the_log(tmp_path: Path) -> None:
    """~450 robots reach the goal: the result (one entry a robot) is logged; no field limit is reached."""
    config = RunConfig.from_scenario("sec3", run_id="big-goal", robots=600, overrides={"goal.y_min_m": 5.0})
    result = run(config, InProc(), tmp_path)
    assert result.failed is None and len(result.robot_steps) > 300, result.robot_steps
    logged = pvfh_swarm.read_log(str(tmp_path / "big-goal.mcap"))
    assert logged.result == result and logged.result is not None and len(logged.result.robot_steps) > 300
    assert any(m.topic.endswith("/world/result") for m in logged.messages)


@pytest.mark.parametrize(
    "override",
    [
        "obstacles=[]",
        'obstacles=[{label = "r", kind = "circle", x_m = 10.0, y_m = 10.0, radius_m = 0.5}]',
        "walk={sigma_r_m = 6.0}",
    ],
)
def test_overrides_of_arrays_and_tables_build_and_run(override: str, tmp_path: Path) -> None:
    # an array or table value makes the record unhashable: the scenario cache must not refuse it
    config = RunConfig.from_scenario("sim2", robots=3, max_steps=3, overrides=[override])
    scenario_of(config)
    assert run(config, log=tmp_path / "api").failed is None
    p = subprocess.run(
        [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--inproc", "--robots", "3", "--max-steps", "3",
         "--set", override, "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert len(list(tmp_path.glob("*.mcap"))) == 1


def test_the_calibration_rule_runs_obstacle_free() -> None:
    from pvfh_swarm.experiments.calibrate import success_rate

    point = success_rate("sim1", 5.0, range(1, 3))
    assert point.runs == 2 and 0 <= point.successes <= 2
