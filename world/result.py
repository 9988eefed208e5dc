"""A run's result as the paper counts it, computed by the world from its engine."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from pvfh_swarm.world.engine import WorldEngine


@dataclass(frozen=True, slots=True)
class RunResult:
    """How a run went, as the paper counts it.

    Attributes:
        run_id: The run.
        scenario: Scenario name.
        policy: Policy name.
        seed: Run seed.
        measure: "goal" or "coverage".
        success: Measure met within the cap (goal: every robot reached it).
        steps: The measure's step (sim1: step of reaching the goal; sim2: step
            of 80% coverage; sec3: the last robot's), None if not met.
        robot_steps: Per robot, the step it reached the goal (goal scenarios).
        final_coverage: Coverage ratio at the end.
        steps_run: Steps actually run.
        robots_lost: Robots whose process was lost during the run.
        missed_deadlines: Commands that missed the step deadline.
        failed: The run could not finish (e.g. the world died); a reason.
    """

    run_id: str
    scenario: str
    policy: str
    seed: int
    measure: str
    success: bool
    steps: int | None
    robot_steps: Mapping[int, int]
    final_coverage: float
    steps_run: int
    robots: int
    robots_lost: tuple[int, ...] = ()
    missed_deadlines: int = 0
    failed: str | None = None
    timings: Mapping[str, float] = field(default_factory=dict, compare=False)
    """Wall-clock seconds of the run, filled in by the orchestrator: `join_s` (start to the first
    tick), `stepping_s` (first tick to the last), `wall_s` (the whole run). Not part of equality:
    two runs with the same seeds are the same run however long they took."""

    def as_dict(self) -> dict[str, Any]:
        """A JSON-able dict."""
        d = dataclasses.asdict(self)
        d["robot_steps"] = {str(k): v for k, v in self.robot_steps.items()}
        d["robots_lost"] = list(self.robots_lost)
        return d


def result_of(
    run_id: str, policy: str, seed: int, engine: WorldEngine, missed: int = 0, failed: str | None = None
) -> RunResult:
    """The run's result from the engine's final state."""
    s = engine.scenario
    if s.measure == "coverage":
        steps = engine.coverage_step
        success = steps is not None
    else:
        reached = [engine.goal_step[r] for r in sorted(engine.goal_step)]
        expected = s.robots - len(engine.lost)
        success = len(reached) >= expected and expected > 0
        steps = max(reached) if success and reached else None
    return RunResult(
        run_id=run_id,
        scenario=s.name,
        policy=policy,
        seed=seed,
        measure=s.measure,
        success=success and failed is None,
        steps=steps,
        robot_steps=dict(sorted(engine.goal_step.items())),
        final_coverage=float(engine.coverage.ratio),
        steps_run=engine.step,
        robots=s.robots,
        robots_lost=tuple(r for r, _ in engine.losses),
        missed_deadlines=missed,
        failed=failed,
    )


def format_result(r: RunResult, target_ratio: float = 0.8) -> str:
    """One summary line for a run (`target_ratio`: the coverage a coverage run aims for)."""
    if r.failed:
        return f"{r.run_id}: FAILED ({r.failed}) after {r.steps_run} steps"
    cov = f"coverage {r.final_coverage:.3f}"
    target = f"{100.0 * target_ratio:g}% coverage"
    if r.measure == "coverage":
        what = f"{target} at step {r.steps}" if r.steps is not None else f"{target} not reached"
    elif r.robots == 1:
        what = f"goal at step {r.robot_steps[0]}" if 0 in r.robot_steps else "goal not reached"
    else:
        got = ", ".join(str(v) for v in sorted(r.robot_steps.values()))
        what = f"{len(r.robot_steps)}/{r.robots} robots reached the area ({got or '-'})"
    lost = f", {len(r.robots_lost)} robots lost" if r.robots_lost else ""
    miss = f", {r.missed_deadlines} missed deadlines" if r.missed_deadlines else ""
    ok = "success" if r.success else "no success"
    stepping = r.timings.get("stepping_s", 0.0)
    rate = f"; {r.robots * r.steps_run / stepping:,.0f} robot-steps/s" if stepping > 0 else ""
    return f"{r.run_id}: {ok}; {what}; {cov}; {r.steps_run} steps{lost}{miss}{rate}"


def result_json(result: RunResult) -> str:
    """The result as compact JSON (carried in the run_finished event's detail)."""
    return json.dumps(result.as_dict(), separators=(",", ":"), sort_keys=True)


def result_from_json(text: str) -> RunResult:
    """Inverse of `result_json`."""
    d = json.loads(text)
    d["robot_steps"] = {int(k): v for k, v in d["robot_steps"].items()}
    d["robots_lost"] = tuple(d["robots_lost"])
    d.pop("extra", None)  # logs written before timings existed
    return RunResult(**d)
