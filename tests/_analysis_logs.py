"""Hand-made run logs for the analysis tests: real MCAP files, written by the real recorder.

`write_goal_log` writes what a one-robot goal run would leave behind, with every way a
run can end (or not) under the caller's control, so each table value can be computed
by hand.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

from pvfh_swarm.analysis.summary import SummaryRow
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.orchestrator.log.format import (
    RESULT_METADATA,
    SCENARIO_ATTACHMENT,
    SCENARIO_MEDIA_TYPE,
    LoggedRun,
    result_record,
)
from pvfh_swarm.orchestrator.log.recorder import McapRecorder
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Event, Feedback, RunResult, Tick


def spec(
    scenario: str, policy: str, seed: int, max_steps: int | None = None, overrides: tuple[str, ...] = ()
) -> RunConfig:
    """A run of a shipped scenario, with the id the hand-made logs have."""
    return RunConfig.from_scenario(
        scenario, run_id=f"{scenario}-{policy}-s{seed}-hand", policy=policy, seed=seed, max_steps=max_steps,
        overrides=overrides,
    )  # fmt: skip


def write_goal_log(
    path: Path,
    run: RunConfig,
    goal_step: int | None,
    steps_run: int,
    result: str = "metadata",
    hostile: int = 0,
    started: bool = True,
    failed: str | None = None,
    world_killed_at: int | None = None,
    forged: Sequence[tuple[str, bytes]] = (),
    record: Mapping[str, str] | None = None,
) -> None:
    """A one-robot goal run: the robot sits at the start until `goal_step`, then in the goal area.

    Args:
        path: The log to write.
        run: The run (its metadata and scenario attachment are logged).
        goal_step: The step the robot reaches the goal area, None for never.
        steps_run: The last step logged.
        result: "metadata" (result record, result message and final event), "event" (only the
            result message and the event) or
            "none" (neither: the analysis must recompute it).
        hostile: Pairs of undecodable payloads to add.
        started: Whether the world's `run_started` event is logged.
        failed: The result's `failed` reason; the final event is then `run_failed`, as the world sends it.
        world_killed_at: Log the orchestrator's `world_killed` event at this step.
        forged: (key, payload) pairs a peer published, logged after the world's last message.
        record: The result record to write instead of the true one's (with result "metadata").
    """
    scen = scenario_of(run)
    sx, sy = scen.start.place(scen.robots)[0]
    gx, gy = scen.goal.x_m, scen.goal.y_m
    attachments = [(SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, run.scenario_toml.encode())]
    rid = run.run_id
    logged = LoggedRun(run, "inproc", scen.measure, scen.coverage.target_ratio, "test")
    with McapRecorder(path, logged.to_record(), attachments) as rec:
        t = 1

        def put(key: str, payload: bytes) -> None:
            nonlocal t
            rec.write(key, payload, t)
            t += 1

        if started:
            put(keys.world_event(rid), encode(Event(step=0, name="run_started", detail=run.policy)))
        for step in range(steps_run + 1):
            inside = goal_step is not None and step >= goal_step
            x, y = (gx, gy) if inside else (sx, sy)
            put(keys.contact(rid, 0), encode(Feedback(0, step, x, y, 0.0, gx, gy, True, None)))
            put(keys.tick(rid), encode(Tick(step, 0.01 * step, (0,), gx, gy)))
            if world_killed_at == step:
                why = f"--kill at step {step}"
                put(keys.orchestrator_event(rid), encode(Event(step=step, name="world_killed", detail=why)))
        for _ in range(hostile):
            put(keys.contact(rid, 0), b"\x81\xa1v\xcd\xff\xff")  # wrong version
            put(keys.tick(rid), b"\xc1\xc1\xc1")  # not msgpack at all
        res = RunResult(
            run_id=rid,
            scenario=scen.name,
            policy=run.policy,
            seed=run.seed,
            measure=scen.measure,
            success=goal_step is not None and failed is None,
            steps=goal_step,
            robot_steps={0: goal_step} if goal_step is not None else {},
            final_coverage=0.01 * steps_run,
            steps_run=steps_run,
            robots=1,
            failed=failed,
        )
        if result in ("metadata", "event"):
            name = "run_finished" if failed is None else "run_failed"
            put(keys.world_result(rid), encode(res))
            put(keys.world_event(rid), encode(Event(step=steps_run, name=name)))
        for key, payload in forged:
            put(key, payload)
        if result == "metadata":
            rec.add_metadata(RESULT_METADATA, dict(record) if record is not None else result_record(res))


def summary_rows(table_json: Path) -> list[SummaryRow]:
    """The summary rows a `table.json` holds (its lists back as the rows' tuples)."""
    rows = json.loads(table_json.read_text(encoding="utf-8"))
    return [SummaryRow(**{k: tuple(v) if isinstance(v, list) else v for k, v in r.items()}) for r in rows]
