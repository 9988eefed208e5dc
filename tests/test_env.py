"""`pvfh_swarm.env`: PettingZoo's own API and seed tests, and the environment as the runner's engine.

Small runs only (a few robots, a few dozen steps): the API test's 1000 cycles end
at the step cap long before, and reset; the equivalence runs take tens of steps.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("pettingzoo", reason="the rl extra (pettingzoo, gymnasium) is not installed")

from pettingzoo.test import parallel_api_test, parallel_seed_test

from pvfh_swarm import run
from pvfh_swarm.agent.brain import RobotBrain
from pvfh_swarm.agent.policies import POLICY_NAMES
from pvfh_swarm.config.faults import FaultPlan, KillPlan
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.env import SwarmEnv, parallel_env
from pvfh_swarm.env.actions import KNOBS
from pvfh_swarm.env.observation import OBS_FIELDS, OBS_SIZE
from pvfh_swarm.protocol.messages import Feedback, Tick
from pvfh_swarm.world.engine import command_limit_m

SMALL = [("sim2", 3, 40), ("sim1", 1, 40), ("sec3", 3, 40)]
"""(scenario, robots, max_steps): a coverage scenario and two goal scenarios, kept small."""


@pytest.mark.parametrize(("scenario", "robots", "max_steps"), SMALL)
def test_pettingzoo_parallel_api_and_seed_tests(scenario: str, robots: int, max_steps: int) -> None:
    env = parallel_env(scenario, robots=robots, max_steps=max_steps)
    parallel_api_test(env, num_cycles=1000)
    parallel_seed_test(lambda: parallel_env(scenario, robots=robots, max_steps=max_steps))


def test_policy_params_actions_pass_the_api_test() -> None:
    env = parallel_env("sim2", robots=3, max_steps=30, action="policy_params", policy="stress")
    assert env.action_space("robot_0").shape == (5,)
    parallel_api_test(env, num_cycles=1000)


def test_spaces_are_the_same_objects_on_every_call_and_agents_are_named() -> None:
    env = parallel_env("sim2", robots=3, max_steps=5)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]
    for agent in env.possible_agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
    assert env.observation_space("robot_0") is not env.observation_space("robot_1")  # seeded one by one
    obs, _ = env.reset(seed=3)
    assert env.observation_space("robot_0").shape == (OBS_SIZE,) == obs["robot_0"].shape
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    low, high = env.action_space("robot_0").low, env.action_space("robot_0").high
    assert low.tolist() == [0.0, 0.0] and high[1] == env.scenario.walk.step_max_m


def test_the_observation_is_the_robots_feedback() -> None:
    env = parallel_env("sim2", robots=2, max_steps=5)
    env.reset(seed=1)
    obs, _, _, _, infos = env.step({"robot_0": np.array([0.0, 0.5]), "robot_1": np.array([np.pi, 0.0])})
    fb: Feedback = infos["robot_0"]["feedback"]
    o = dict(zip(OBS_FIELDS, obs["robot_0"].tolist(), strict=True))
    assert (o["x_m"], o["y_m"], o["heading_rad"]) == (fb.x, fb.y, fb.heading)
    assert (o["centre_dx_m"], o["centre_dy_m"]) == (fb.centre_x - fb.x, fb.centre_y - fb.y)
    assert o["step_m"] == pytest.approx(0.5) and o["contact"] == 0.0  # sim2 starts in the open
    assert obs["robot_1"][OBS_FIELDS.index("step_m")] == 0.0


def test_coverage_reward_is_the_shared_gain_and_the_cap_truncates() -> None:
    env = parallel_env("sim2", robots=2, max_steps=3)
    env.reset(seed=1)
    before = env.engine.coverage.ratio
    for step in range(1, 4):
        _, rewards, terms, truncs, _ = env.step({a: np.array([1.0, 1.0]) for a in env.agents})
        assert rewards["robot_0"] == rewards["robot_1"] == pytest.approx(env.engine.coverage.ratio - before)
        before = env.engine.coverage.ratio
        assert not any(terms.values()) and all(truncs.values()) == (step == 3)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_a_lost_robot_terminates_and_leaves_agents() -> None:
    faults = FaultPlan(kills=(KillPlan(1, 2),))
    env = parallel_env("sim2", robots=3, max_steps=10, faults=faults)
    env.reset(seed=1)
    env.step({a: np.array([0.0, 0.1]) for a in env.agents})
    _, _, terms, _, infos = env.step({a: np.array([0.0, 0.1]) for a in env.agents})
    assert terms == {"robot_0": False, "robot_1": True, "robot_2": False} and infos["robot_1"]["lost"]
    assert env.agents == ["robot_0", "robot_2"]


def brain_actions(brains: dict[int, RobotBrain], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Each live robot's move as its built-in brain decides it from the feedback in `infos`."""
    out = {}
    for agent, info in infos.items():
        if not info.get("lost"):
            cmd = brains[info["feedback"].robot].on_feedback(info["feedback"]).command
            out[agent] = np.array([cmd.heading, cmd.distance])
    return out


def test_goal_reward_and_termination_on_a_goal_scenario() -> None:
    env = parallel_env("sim1", max_steps=200, step_limit_m=10.0)
    brains = {0: RobotBrain(0, "pvfh", env.scenario, 1)}
    _, infos = env.reset(seed=1)
    got: list[float] = []
    while env.agents:
        _, rewards, terms, truncs, infos = env.step(brain_actions(brains, infos))
        got.append(rewards["robot_0"])
    assert env.engine.goal_step == {0: 69}  # p-VFH's robot reaches the area at step 69 with seed 1
    assert terms == {"robot_0": True} and truncs == {"robot_0": False}
    assert len(got) == 69 and got[-1] == 1.0 and sum(got) == 1.0


def test_bad_options_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="render_mode 'human'"):
        parallel_env("sim2", robots=2, render_mode="human")
    with pytest.raises(ValueError, match="action 'turn'"):
        parallel_env("sim2", robots=2, action="turn")
    with pytest.raises(ValueError, match=r"policy_params.*'none'"):
        parallel_env("sim2", robots=2, action="policy_params", policy="none")
    with pytest.raises(ValueError, match="reward 'speed'"):
        parallel_env("sim2", robots=2, reward="speed")
    with pytest.raises(ValueError, match="step_limit_m"):
        parallel_env("sim2", robots=2, step_limit_m=-1.0)
    with pytest.raises(ValueError, match="world kill"):
        parallel_env("sim2", robots=2, faults=FaultPlan(kills=(KillPlan(-1, 3),)))


def test_rgb_array_is_the_trajectory_figure_so_far() -> None:
    env = parallel_env("sim2", robots=2, max_steps=5, render_mode="rgb_array")
    env.reset(seed=1)
    first = env.render()
    env.step({a: np.array([0.0, 1.0]) for a in env.agents})
    frame = env.render()
    assert first is not None and frame is not None
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert not np.array_equal(first, frame)  # the paths grew
    assert parallel_env("sim2", robots=2).render() is None


# -- the same engine, provably ------------------------------------------------------------------


def drive_with_brains(env: SwarmEnv, seed: int) -> tuple[list[float], list[tuple[int, int, float, float]]]:
    """Run `env` to its end with each robot's built-in brain deciding its move, as an agent node does.

    Returns:
        The coverage after every step, and every robot's pose (robot, step, x, y) as fed back.
    """
    config = env.config
    brains = {r: RobotBrain(r, config.policy, env.scenario, seed) for r in range(config.robots)}
    _, infos = env.reset(seed=seed)
    coverage = [env.engine.coverage.ratio]
    poses: list[tuple[int, int, float, float]] = []
    while env.agents:
        actions = {}
        for agent in env.agents:
            fb: Feedback = infos[agent]["feedback"]
            poses.append((fb.robot, fb.step, fb.x, fb.y))
            cmd = brains[fb.robot].on_feedback(fb).command
            actions[agent] = np.array([cmd.heading, cmd.distance])
        _, _, _, _, infos = env.step(actions)
        coverage.append(env.engine.coverage.ratio)
    for info in infos.values():
        fb = info["feedback"]
        if not info.get("lost"):
            poses.append((fb.robot, fb.step, fb.x, fb.y))
    return coverage, sorted(poses)


def run_inproc(config: RunConfig, tmp_path: Path) -> tuple[Any, list[float], list[tuple[int, int, float, float]]]:
    """The runner's in-process run of `config`: its result, coverage per tick and every fed-back pose."""
    coverage: list[float] = []
    poses: list[tuple[int, int, float, float]] = []

    def view(msg: Any, log_time_ns: int) -> None:
        del log_time_ns
        if isinstance(msg, Tick):
            coverage.append(msg.coverage)
        elif isinstance(msg, Feedback):
            poses.append((msg.robot, msg.step, msg.x, msg.y))

    result = run(config, log=tmp_path / f"{config.run_id}.mcap", view=view)
    return result, coverage, sorted(poses)


CASES = [(policy, "sim2", 4, 40, ()) for policy in POLICY_NAMES] + [
    ("pvfh", "sec3", 3, 30, ()),
    ("stress", "sim2", 3, 30, (KillPlan(1, 5),)),
]


@pytest.mark.parametrize(("policy", "scenario", "robots", "max_steps", "kills"), CASES)
def test_the_brains_through_the_env_are_the_inproc_run(
    policy: str, scenario: str, robots: int, max_steps: int, kills: tuple[KillPlan, ...], tmp_path: Path
) -> None:
    """Step for step: the coverage after every step, every robot's fed-back pose, and the result."""
    faults = FaultPlan(kills=kills)
    config = RunConfig.from_scenario(
        scenario, run_id=f"eq-{policy}", robots=robots, policy=policy, seed=5, max_steps=max_steps, faults=faults
    )
    result, coverage, poses = run_inproc(config, tmp_path)
    assert result.failed is None
    limit = command_limit_m(SwarmEnv(config).scenario)  # stress amplifies its steps past the walk's step_max_m
    env = SwarmEnv(config, step_limit_m=limit)
    env_coverage, env_poses = drive_with_brains(env, seed=5)
    assert env_coverage == coverage
    assert env_poses == poses
    mine = env.result()
    assert (mine.steps, mine.steps_run, mine.final_coverage, mine.success, mine.robot_steps, mine.robots_lost) == (
        result.steps,
        result.steps_run,
        result.final_coverage,
        result.success,
        result.robot_steps,
        result.robots_lost,
    )


@pytest.mark.parametrize("policy", ["stress", "vfh", "pvfh"])
def test_policy_params_at_the_configs_own_values_are_the_inproc_run(policy: str, tmp_path: Path) -> None:
    """action="policy_params": each robot's own brain decides; knobs equal to its config change nothing."""
    config = RunConfig.from_scenario("sim2", run_id=f"knobs-{policy}", robots=3, policy=policy, seed=4, max_steps=30)
    result, coverage, _ = run_inproc(config, tmp_path)
    env = SwarmEnv(config, action="policy_params")
    env.reset(seed=4)
    own: Any = env.actions.brains[0].policy  # type: ignore[union-attr]
    action = np.array([float(getattr(own.config, field)) for field in KNOBS[policy]])
    env_coverage = [env.engine.coverage.ratio]
    while env.agents:
        env.step(dict.fromkeys(env.agents, action))
        env_coverage.append(env.engine.coverage.ratio)
    assert env_coverage == coverage and env.result().final_coverage == result.final_coverage
    # and the knobs do act: p-VFH with a wide spread, stress with no amplification (vfh's window changes
    # nothing here: its robots' contacts lie away from the centre they steer for, in any window)
    if policy == "vfh":
        return
    other = action.copy()
    other[0] = {"stress": 0.0, "pvfh": 90.0}[policy]
    env.reset(seed=4)
    while env.agents:
        env.step(dict.fromkeys(env.agents, other))
    assert env.engine.coverage.ratio != result.final_coverage


def test_knobs_that_break_the_policy_contract_lose_the_robot_as_a_run_does() -> None:
    # stress at the top of its knobs' ranges steps A(N) x d_Ray past the field's diagonal after a
    # contact: a robot process would be lost with the policy and the value named; so is the agent here
    env = parallel_env("sim2", robots=3, max_steps=200, action="policy_params", policy="stress")
    env.reset(seed=1)
    top = {a: env.action_space(a).high for a in env.possible_agents}
    reasons: dict[str, str] = {}
    while env.agents and not reasons:
        _, _, terms, _, infos = env.step({a: top[a] for a in env.agents})
        reasons = {a: i["lost_reason"] for a, i in infos.items() if "lost_reason" in i}
        assert all(terms[a] and infos[a]["lost"] for a in reasons)
    assert reasons, "no move outside the contract in 200 steps"
    (agent, why), *_ = reasons.items()
    assert why.startswith("bad move: policy stress returned distance_m=") and agent not in env.agents


def test_knobs_that_break_the_contract_lose_the_robot_at_the_step_the_run_does(tmp_path: Path) -> None:
    """stress at the top of its knobs: the in-process run of those values loses its robots at some steps and
    ends "every robot was lost"; the env given the same knobs loses them at the same steps, before the step
    (a robot that gave up on its feedback is not in the next), and its result says the same."""
    high = SwarmEnv(RunConfig.from_scenario("sim2", robots=3, policy="stress"), action="policy_params")
    top = high.action_space(high.possible_agents[0]).high
    overrides = tuple(f"stress.{k}={float(v)!r}" for k, v in zip(KNOBS["stress"], top, strict=True))
    config = RunConfig.from_scenario("sim2", run_id="top", robots=3, policy="stress", seed=1, max_steps=120,
                                     overrides=overrides)  # fmt: skip
    result, _, _ = run_inproc(config, tmp_path)
    assert result.failed == "every robot was lost" and len(result.robots_lost) == 3  # the case is the one meant
    env = SwarmEnv(config, action="policy_params")
    env.reset(seed=1)
    while env.agents:
        env.step(dict.fromkeys(env.agents, top))
    mine = env.result()
    assert (mine.steps_run, mine.failed, mine.robots_lost, mine.final_coverage) == (
        result.steps_run, result.failed, result.robots_lost, result.final_coverage)  # fmt: skip


def test_a_measure_met_at_the_start_is_an_episode_of_no_step() -> None:
    env = parallel_env("sim2", robots=3, max_steps=20, overrides=["coverage.target_ratio=0.0001"])
    env.reset(seed=1)
    assert env.agents == [] and env.result().steps_run == 0 and env.result().success


def test_an_action_for_no_agent_and_a_step_limit_past_the_field_are_refused() -> None:
    env = parallel_env("sim2", robots=2, max_steps=5)
    env.reset(seed=1)
    with pytest.raises(ValueError, match=r"action for 0: not an agent of this environment"):
        env.step({0: np.array([0.0, 1.0])})
    with pytest.raises(ValueError, match=r"step_limit_m 1000.0: expected metres in \(0, 28.28"):
        parallel_env("sim2", robots=1, max_steps=5, step_limit_m=1000.0)
