"""The swarm as a PettingZoo `ParallelEnv`, on the same engine and run record as `--inproc`.

One environment step is one lockstep world step: each live agent's action
becomes its robot's command (`actions.py`), the `WorldEngine` resolves the
step exactly as the world node does (the same engine, the same fault plan's
losses after it), and each robot's observation is built from the feedback
its agent would have received (`observation.py`). No clock, no bus, no second
physics: stepping the environment with the built-in brains' own commands
reproduces an in-process run of the same `RunConfig` step for step.

Agents are ``robot_0 .. robot_{N-1}``. The run terminates when the scenario's
measure is met (every agent's termination is True) and is truncated at the
step cap; a robot the fault plan loses terminates at that step and leaves
`agents`. Each agent's info holds the world's `Feedback` for it (what a
`RobotBrain` decides from) under ``"feedback"``.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from gymnasium.spaces import Box
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from pvfh_swarm.agent.brain import BadMoveError
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.env.actions import make_actions
from pvfh_swarm.env.observation import observation_bounds, observe
from pvfh_swarm.env.rewards import Reward, StepView, reward_for
from pvfh_swarm.protocol.messages import Feedback
from pvfh_swarm.world.engine import StepOutcome, WorldEngine
from pvfh_swarm.world.result import RunResult, result_of

Obs = NDArray[np.float64]
RENDER_MODES = ("rgb_array",)


class SwarmEnv(ParallelEnv[str, Obs, NDArray[np.float64]]):  # type: ignore[misc]
    """A run of `config` as a parallel multi-agent environment (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"name": "pvfh_swarm_v0", "render_modes": list(RENDER_MODES)}

    def __init__(
        self,
        config: RunConfig,
        *,
        reward: str | Reward | None = None,
        render_mode: str | None = None,
        action: str = "move",
        step_limit_m: float | None = None,
    ) -> None:
        """Build the environment of `config` (reset it before stepping).

        Args:
            config: The run record (`RunConfig.from_scenario`); `reset(seed=...)` replaces its seed.
            reward: ``"coverage"``, ``"goal"``, a `Reward` function, or None for the measure's own.
            render_mode: None or ``"rgb_array"``.
            action: ``"move"`` or ``"policy_params"`` (the config's policy's knobs).
            step_limit_m: The longest move of a ``"move"`` action (default: the walk's step_max_m).

        Raises:
            ValueError: an unknown reward, render mode or action kind, or a fault plan the
                environment cannot play (a world kill, respawns).
        """
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode {render_mode!r}: expected None or one of {', '.join(RENDER_MODES)}")
        if config.faults.world_kill_step() is not None or config.faults.respawn:
            raise ValueError("the environment plays robot losses only: no world kill, no respawn")
        self.config = config
        self.scenario = scenario_of(config)
        self.render_mode = render_mode
        self.reward_fn = reward_for(reward, self.scenario.measure)
        self.actions = make_actions(action, self.scenario, config.policy, step_limit_m)
        self.possible_agents = [f"robot_{i}" for i in range(config.robots)]
        self.agents: list[str] = []
        self._ids = {name: i for i, name in enumerate(self.possible_agents)}
        low, high = observation_bounds(self.scenario)
        self._observation_spaces = {a: Box(low, high, dtype=np.float64) for a in self.possible_agents}
        self._action_spaces = {a: self.actions.space() for a in self.possible_agents}
        self.engine = WorldEngine(self.scenario, range(config.robots))
        self.feedback: dict[int, Feedback] = {}
        self.paths: dict[int, list[tuple[float, float]]] = {}
        """Each robot's positions so far (the rendered trajectories)."""
        self.contacts: list[tuple[float, float]] = []
        """Every contact point so far (rendered as red crosses)."""

    def observation_space(self, agent: str) -> Box:
        """The agent's observation space (the same object on every call)."""
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> Box:
        """The agent's action space (the same object on every call)."""
        return self._action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Obs], dict[str, dict[str, Any]]]:
        """Start the run anew (step 0: every robot at its start); `seed` becomes the run seed."""
        del options
        if seed is not None:
            self.config = self.config.replace(seed=seed)
        robots = range(self.config.robots)
        self.engine = WorldEngine(self.scenario, robots)
        self.actions.reset(list(robots), self.scenario, self.config.seed)
        self.feedback = {}
        self._last_obs: dict[str, Obs] = {}
        self.paths = {r: [] for r in robots}
        self.contacts = []
        outcome = self.engine.start()
        over = self.engine.done  # (the measure met at the start: the world's run is over at step 0 too)
        self.agents = [] if over else [self.possible_agents[r] for r in self.engine.live]
        return self._observe(outcome), self._infos(outcome)

    def step(self, actions: dict[str, Any]) -> tuple[
        dict[str, Obs], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]
    ]:  # fmt: skip
        """One world step: each live agent's action is its robot's next command (absent: it stays)."""
        engine = self.engine
        if not self.agents:
            raise RuntimeError("the run is over: reset the environment")
        commands = {}
        bad: dict[int, str] = {}
        for agent, action in actions.items():
            robot = self._ids.get(agent)
            if robot is None:
                raise ValueError(f"action for {agent!r}: not an agent of this environment (robot_0, robot_1, ...)")
            if not engine.is_live(robot):
                continue  # a finished agent's action: PettingZoo's convention is to ignore it
            try:
                cmd = self.actions.command(self.feedback[robot], action)
            except BadMoveError as exc:  # knobs that make its policy break the contract: lost, as a robot is
                bad[robot] = str(exc)
                continue
            if cmd.distance <= engine.limit_m:  # the world node drops a longer one: the robot stays
                commands[robot] = cmd
        for robot in sorted(bad):  # it gave up on its last feedback: lost before this step, as the world loses it
            engine.remove(robot)
        if not engine.live:  # every robot lost so: the world ends the run without the step
            return self._ended_by(bad)
        before, movers = engine.coverage.ratio, list(engine.live)
        outcome = engine.resolve(commands)
        faults = self.config.faults
        planned = faults.losses_at(self.config.seed, engine.step, engine.live) if faults.active else []
        for robot in planned:
            engine.remove(robot)  # after the step, as the world node applies a planned loss
        lost = [*planned, *sorted(bad)]
        rewards_by_id = self.reward_fn(StepView(engine, outcome, before, movers))
        over = engine.done or not engine.live
        truncated = over and not self._measure_met()
        obs, infos = self._observe(outcome), self._infos(outcome)
        obs |= self._last_of(bad, infos)
        robots = [*movers, *sorted(bad)]
        names = [self.possible_agents[r] for r in robots]
        rewards = {a: float(rewards_by_id.get(r, 0.0)) for a, r in zip(names, robots, strict=True)}
        terms = {a: (over and not truncated) or r in lost for a, r in zip(names, robots, strict=True)}
        truncs = {a: truncated and not terms[a] for a in names}
        for robot in lost:
            infos[self.possible_agents[robot]]["lost"] = True
            if robot in bad:
                infos[self.possible_agents[robot]]["lost_reason"] = f"bad move: {bad[robot]}"
        self.agents = [] if over else [self.possible_agents[r] for r in engine.live]
        return obs, rewards, terms, truncs, infos

    def _last_of(self, bad: dict[int, str], infos: dict[str, dict[str, Any]]) -> dict[str, Obs]:
        """The robots lost before the step (no feedback for it): their last observation; their infos say why."""
        out = {}
        for robot in sorted(bad):
            name = self.possible_agents[robot]
            out[name] = self._last_obs[name]
            infos[name] = {"feedback": self.feedback[robot], "lost": True, "lost_reason": f"bad move: {bad[robot]}"}
        return out

    def _ended_by(self, bad: dict[int, str]) -> tuple[
        dict[str, Obs], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]
    ]:  # fmt: skip
        """The step at which every robot left was lost before it (the run ends, no step resolved)."""
        infos: dict[str, dict[str, Any]] = {}
        obs = self._last_of(bad, infos)
        self.agents = []
        return obs, dict.fromkeys(obs, 0.0), dict.fromkeys(obs, True), dict.fromkeys(obs, False), infos

    def result(self) -> RunResult:
        """The run's result as the world would publish it now (`pvfh-orchestrate` prints the same)."""
        config = self.config
        failed = None if self.engine.live else "every robot was lost"  # as the world ends such a run
        return result_of(config.run_id, config.policy, config.seed, self.engine, failed=failed)

    def _measure_met(self) -> bool:
        engine = self.engine
        if self.scenario.measure == "coverage":
            return engine.coverage_step is not None
        return bool(engine.live) and all(r in engine.goal_step for r in engine.live)

    def _observe(self, outcome: StepOutcome) -> dict[str, Obs]:
        """Every fed-back robot's observation; remembers its feedback and path."""
        out = {}
        for fb in outcome.feedbacks:
            path = self.paths[fb.robot]
            step_m = math.hypot(fb.x - path[-1][0], fb.y - path[-1][1]) if path else 0.0
            path.append((fb.x, fb.y))
            self.feedback[fb.robot] = fb
            c = fb.contact
            if c is not None:
                self.contacts.append((c.x, c.y))
            out[self.possible_agents[fb.robot]] = observe(fb.x, fb.y, fb.heading, fb.centre_x, fb.centre_y, step_m, c)
        self._last_obs.update(out)
        return out

    def _infos(self, outcome: StepOutcome) -> dict[str, dict[str, Any]]:
        return {self.possible_agents[fb.robot]: {"feedback": fb} for fb in outcome.feedbacks}

    def render(self) -> NDArray[np.uint8] | None:
        """With ``render_mode="rgb_array"``: the trajectory figure of the run so far, as an RGB image."""
        if self.render_mode is None:
            return None
        from pvfh_swarm.env.render import trajectory_frame  # matplotlib: the analysis extra

        return trajectory_frame(self.scenario, self.paths, self.contacts, f"step {self.engine.step}")

    def close(self) -> None:
        """Nothing to release (no process, no file, no figure kept)."""
