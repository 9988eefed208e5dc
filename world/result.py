"""A run's result as the paper counts it, computed by the world from its engine.

The result is one typed message, `RunResult` (`pvfh_swarm.protocol.messages`):
msgpack on the bus, and `result_json` / `result_from_json` (the same fields as
JSON) on the world's standard output, in the log's result record and in
`pvfh-orchestrate --json`.
"""

from __future__ import annotations

from typing import Any

import msgspec

from pvfh_swarm.protocol.messages import MAX_STR_CHARS, RunResult
from pvfh_swarm.world.engine import WorldEngine

__all__ = ["RunResult", "as_dict", "format_result", "result_from_json", "result_json", "result_of"]

_JSON_DECODER = msgspec.json.Decoder(RunResult)


def result_of(
    run_id: str, policy: str, seed: int, engine: WorldEngine, missed: int = 0, failed: str | None = None
) -> RunResult:
    """The run's result from the engine's final state."""
    s = engine.scenario
    if s.measure == "coverage":
        steps = engine.coverage_step
        success = steps is not None
    else:  # every robot not lost at the end got there (one lost after it got there counts for no other)
        counted = [r for r in range(s.robots) if r not in engine.lost]
        success = bool(counted) and all(r in engine.goal_step for r in counted)
        steps = max(engine.goal_step[r] for r in counted) if success else None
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
        robots_lost=tuple(sorted({r for r, _ in engine.losses})),
        losses=len(engine.losses),
        missed_deadlines=missed,
        failed=None if failed is None else reason(failed),
    )


def reason(text: str) -> str:
    """`text` cut to what a result's `failed` field holds."""
    return text if len(text) <= MAX_STR_CHARS else text[: MAX_STR_CHARS - 3] + "..."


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
    mixed = f"; policies {r.policy}" if "=" in r.policy else ""  # a mixed run's label (config.groups)
    return f"{r.run_id}: {ok}{mixed}; {what}; {cov}; {r.steps_run} steps{lost}{miss}{rate}"


def as_dict(result: RunResult) -> dict[str, Any]:
    """The result's fields as JSON-able builtins (without the kind and version tags)."""
    d: dict[str, Any] = msgspec.to_builtins(result)
    d.pop("k", None)
    d.pop("v", None)
    return d


def result_json(result: RunResult) -> str:
    """The result as one line of JSON (the world's standard output, the log's record)."""
    return msgspec.json.encode(result).decode()


def result_from_json(text: str | bytes) -> RunResult:
    """Inverse of `result_json`.

    Raises:
        ValueError: not the JSON of a valid result (msgspec's errors are ValueErrors).
    """
    return _JSON_DECODER.decode(text)
