"""What a run is: its parameters, its id, its result; shared by both modes."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from typing import Any

from agent.policies import POLICY_NAMES, policy_config
from protocol import keys
from protocol.messages import Message
from world.engine import WorldEngine
from world.scenario import Scenario, ScenarioError, load_scenario, with_robots

Sink = Callable[[str, Message], None]
"""Where a run's messages go: (key, message); the recorder, or nothing."""


def package_version() -> str:
    """The installed pvfh-swarm version."""
    try:
        return importlib_metadata.version("pvfh-swarm")
    except importlib_metadata.PackageNotFoundError:
        return "0+unknown"


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run's parameters (what goes into the log's metadata)."""

    run_id: str
    scenario: Scenario
    policy: str
    seed: int
    max_steps: int
    transport: str
    overrides: tuple[str, ...] = ()

    @property
    def robots(self) -> int:
        """Number of robots."""
        return self.scenario.robots

    def metadata(self) -> dict[str, str]:
        """The MCAP metadata record: every parameter as a string."""
        return {
            "run_id": self.run_id,
            "scenario": self.scenario.name,
            "scenario_source": self.scenario.source,
            "policy": self.policy,
            "robots": str(self.robots),
            "seed": str(self.seed),
            "max_steps": str(self.max_steps),
            "measure": self.scenario.measure,
            "target_ratio": repr(self.scenario.coverage.target_ratio),
            "transport": self.transport,
            "overrides": json.dumps(list(self.overrides)),
            "package_version": package_version(),
        }


def prepare_scenario(
    scenario: str, robots: int | None, max_steps: int | None, overrides: Sequence[str] = ()
) -> Scenario:
    """Load a scenario, apply overrides, robot count and step cap, validate all.

    Raises:
        ScenarioError: naming what was wrong.
    """
    s = load_scenario(scenario, overrides)
    if robots is not None:
        s = with_robots(s, robots)
    if max_steps is not None:
        if max_steps < 1:
            raise ScenarioError(f"--max-steps must be >= 1, got {max_steps}")
        s = dataclasses.replace(s, max_steps=max_steps)
    for name in POLICY_NAMES:
        try:
            policy_config(name, s.policy_params)
        except ValueError as exc:
            raise ScenarioError(f"{s.source}: {exc}") from None
    return s


def make_run_id(scenario: str, policy: str, seed: int, stamp: str) -> str:
    """A run id that is a valid key segment: scenario-policy-s<seed>-<stamp>."""
    raw = f"{scenario}-{policy}-s{seed}-{stamp}"
    clean = "".join(c if c.isalnum() or c in "-_" else "_" for c in raw)[:64]
    return keys.check_run_id(clean)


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
    extra: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """A JSON-able dict."""
        d = dataclasses.asdict(self)
        d["robot_steps"] = {str(k): v for k, v in self.robot_steps.items()}
        d["robots_lost"] = list(self.robots_lost)
        return d


def result_of(spec: RunSpec, engine: WorldEngine, missed: int = 0, failed: str | None = None) -> RunResult:
    """The run's result from the engine's final state."""
    s = spec.scenario
    if s.measure == "coverage":
        steps = engine.coverage_step
        success = steps is not None
    else:
        reached = [engine.goal_step[r] for r in sorted(engine.goal_step)]
        expected = s.robots - len(engine.lost)
        success = len(reached) >= expected and expected > 0
        steps = max(reached) if success and reached else None
    return RunResult(
        run_id=spec.run_id,
        scenario=s.name,
        policy=spec.policy,
        seed=spec.seed,
        measure=s.measure,
        success=success and failed is None,
        steps=steps,
        robot_steps=dict(sorted(engine.goal_step.items())),
        final_coverage=float(engine.coverage.ratio),
        steps_run=engine.step,
        robots=s.robots,
        robots_lost=tuple(engine.lost),
        missed_deadlines=missed,
        failed=failed,
    )


def format_result(r: RunResult) -> str:
    """One summary line for a run."""
    if r.failed:
        return f"{r.run_id}: FAILED ({r.failed}) after {r.steps_run} steps"
    cov = f"coverage {r.final_coverage:.3f}"
    if r.measure == "coverage":
        what = f"80% coverage at step {r.steps}" if r.steps is not None else "80% coverage not reached"
    elif r.robots == 1:
        what = f"goal at step {r.robot_steps[0]}" if 0 in r.robot_steps else "goal not reached"
    else:
        got = ", ".join(str(v) for v in sorted(r.robot_steps.values()))
        what = f"{len(r.robot_steps)}/{r.robots} robots reached the area ({got or '-'})"
    lost = f", {len(r.robots_lost)} robots lost" if r.robots_lost else ""
    miss = f", {r.missed_deadlines} missed deadlines" if r.missed_deadlines else ""
    ok = "success" if r.success else "no success"
    return f"{r.run_id}: {ok}; {what}; {cov}; {r.steps_run} steps{lost}{miss}"


def finite(*values: float) -> bool:
    """Whether every value is a finite float."""
    return all(math.isfinite(v) for v in values)
