"""Closed loop in one process: every policy on every map, determinism, invariants, messages."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from pvfh_swarm.config.policies import BUILTIN_POLICIES as POLICY_NAMES
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.orchestrator.inproc import run_inproc
from pvfh_swarm.protocol.codec import decode
from pvfh_swarm.protocol.messages import Answer, Event, Feedback, Message, Tick
from pvfh_swarm.world.geometry import Geometry
from pvfh_swarm.world.result import RunResult

MakeConfig = Callable[..., RunConfig]


def collect(spec: RunConfig) -> tuple[list[tuple[str, Message]], RunResult]:
    out: list[tuple[str, Message]] = []
    result = run_inproc(spec, lambda key, payload, _ns: out.append((key, decode(payload))))
    return out, result


@pytest.mark.parametrize("policy", POLICY_NAMES)
@pytest.mark.parametrize("scenario", ["sim1", "sim2"])
def test_every_policy_runs_to_the_cap(scenario: str, policy: str, make_config: MakeConfig) -> None:
    # An unreachable measure forces the run to its step cap.
    never = ("coverage.target_ratio=1.0",) if scenario == "sim2" else ("goal.radius_m=0.001",)
    spec = make_config(scenario, policy=policy, overrides=never)
    msgs, result = collect(spec)
    assert result.steps_run == spec.max_steps
    scen = scenario_of(spec)
    geo = Geometry(scen.field, scen.obstacles)
    poses = [m for _, m in msgs if isinstance(m, Answer)]
    assert len(poses) == spec.robots * (spec.max_steps + 1)
    for p in poses:
        assert geo.is_free(p.x, p.y), p
    ticks = [m.coverage for _, m in msgs if isinstance(m, Tick)]
    assert ticks == sorted(ticks) and 0.0 < ticks[-1] <= 1.0


def test_same_seed_same_messages_other_seed_other_messages(make_config: MakeConfig) -> None:
    a, ra = collect(make_config("sim2", policy="pvfh", seed=5, max_steps=60))
    b, rb = collect(make_config("sim2", policy="pvfh", seed=5, max_steps=60))
    assert a == b and ra == rb
    c, _ = collect(make_config("sim2", policy="pvfh", seed=6, max_steps=60))
    assert [m for _, m in a if isinstance(m, Answer)] != [m for _, m in c if isinstance(m, Answer)]


def test_robots_draw_different_streams(make_config: MakeConfig) -> None:
    msgs, _ = collect(make_config("sim2", policy="none", max_steps=5))
    first = [m.command() for _, m in msgs if isinstance(m, Answer) and m.step == 0]
    assert len({(c.heading, c.distance) for c in first}) == len(first) == 10


def test_each_step_carries_feedback_and_one_answer_per_robot(make_config: MakeConfig) -> None:
    """Per robot and step one publication each way: its feedback down, one answer (pose and command) up."""
    spec = make_config(
        "sim2", policy="stress", max_steps=3, overrides=("coverage.target_ratio=1.0",), run_id="t-sim2-stress-1"
    )
    msgs, _ = collect(spec)
    for step in range(4):
        fb = [m for _, m in msgs if isinstance(m, Feedback) and m.step == step]
        po = [m.pose() for _, m in msgs if isinstance(m, Answer) and m.step == step]
        cm = [m.command() for _, m in msgs if isinstance(m, Answer) and m.step == step]
        assert [m.robot for m in fb] == [m.robot for m in po] == [m.robot for m in cm] == list(range(10))
        assert {c.step for c in cm} == {step + 1}
        for f, p in zip(fb, po, strict=True):
            assert (f.x, f.y, f.heading) == (p.x, p.y, p.heading)
    keys = {k for k, _ in msgs}
    assert "pvfh/t-sim2-stress-1/robot/3/pose" in keys
    assert not [k for k in keys if k.endswith("/cmd")]  # protocol 4: no command key
    robot_keys = [k for k, m in msgs if "/robot/" in k and not isinstance(m, Event)]
    assert len(robot_keys) == 2 * 10 * 4  # 4 steps' feedback (0..3) and 4 answers, per robot
    assert "pvfh/t-sim2-stress-1/robot/3/contact" in keys
    assert "pvfh/t-sim2-stress-1/world/step" in keys


def test_results_count_as_the_paper_does(make_config: MakeConfig) -> None:
    # Both outcomes of each measure, each checked against the messages (seeds 1 and 2 of sim1
    # are a success and a failure; sim2 reaches 80% within its cap, and not within 30 steps).
    def in_goal(m: Message) -> bool:
        return isinstance(m, Feedback) and math.hypot(m.x - 10.0, m.y - 17.0) <= 3.0

    msgs, r = collect(make_config("sim1", policy="pvfh", seed=1))
    first = min(m.step for _, m in msgs if isinstance(m, Feedback) and in_goal(m))
    assert r.success and r.steps == r.robot_steps[0] == first == r.steps_run < 200
    msgs, r = collect(make_config("sim1", policy="pvfh", seed=2))
    assert not any(in_goal(m) for _, m in msgs)
    assert not r.success and r.steps is None and r.robot_steps == {} and r.steps_run == 200
    msgs, r2 = collect(make_config("sim2", policy="backstep", seed=2))
    ticks = [m for _, m in msgs if isinstance(m, Tick)]
    assert r2.success and r2.steps == r2.steps_run == min(t.step for t in ticks if t.coverage >= 0.8)
    assert r2.final_coverage == ticks[-1].coverage >= 0.8
    msgs, r3 = collect(make_config("sim2", policy="backstep", seed=2, max_steps=30))
    ticks = [m for _, m in msgs if isinstance(m, Tick)]
    assert not r3.success and r3.steps is None and r3.steps_run == 30
    assert r3.final_coverage == ticks[-1].coverage < 0.8


def test_a_policy_that_raises_stops_its_robot_and_the_world_loses_it(
    monkeypatch: pytest.MonkeyPatch, make_config: MakeConfig
) -> None:
    """A decide() that raises (a buggy plugin): the robot stops loudly, as its process would exit."""
    from pvfh_swarm.agent.policies.pvfh import ProbabilisticVFH

    calls = {"n": 0}
    real = ProbabilisticVFH.decide

    def flaky(self: ProbabilisticVFH, state, contact, rng):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if state.robot == 1 and state.step == 5:
            raise RuntimeError("a bug in a policy (expected by the test)")
        return real(self, state, contact, rng)

    monkeypatch.setattr(ProbabilisticVFH, "decide", flaky)
    result = run_inproc(make_config("sim2", policy="pvfh", max_steps=20, overrides=("coverage.target_ratio=1.0",)))
    assert result.failed is None and result.steps_run == 20
    assert result.robots_lost == (1,)


def test_run_finished_counts_the_answers_to_the_final_feedback(make_config: MakeConfig) -> None:
    msgs, r = collect(make_config("sim2", policy="none", max_steps=4, overrides=("coverage.target_ratio=1.0",)))
    (end,) = [m for k, m in msgs if isinstance(m, Event) and m.name == "run_finished" and k.endswith("world/event")]
    final = [m for _, m in msgs if isinstance(m, Answer) and m.step == end.step]
    assert end.step == r.steps_run == 4
    assert end.value == len(final) == 10


def test_runs_of_one_scenario_text_share_its_parse_and_others_do_not() -> None:
    """A sweep's runs differ in seed, policy and run id: one parse of their scenario serves them all
    (each run had parsed its TOML again); another override, size or text is another scenario."""
    base = RunConfig.from_scenario("sim2", robots=6, max_steps=40, overrides=("walk.mu_m=2.5",))
    first = scenario_of(base)
    for other in (base.replace(seed=9), base.replace(policy="stress"), base.replace(run_id="another")):
        assert scenario_of(other) is first
    assert scenario_of(base.replace(robots=7)).robots == 7 and scenario_of(base.replace(max_steps=41)).max_steps == 41
    retuned = RunConfig.from_scenario("sim2", robots=6, max_steps=40, overrides=("walk.mu_m=3.0",))
    assert scenario_of(retuned) is not first and scenario_of(retuned).walk.mu_m == 3.0
    assert scenario_of(base, sized=False) is not first
