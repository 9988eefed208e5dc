"""The flags that define a run, declared once for every command that starts one.

`pvfh-orchestrate` and `pvfh-world` take the same options for what a run is
(scenario, robots, policy or policy map, seed, cap, overrides, faults, deadline, pace) and
for how its router is secured; each is declared here, once, with its help
and bounds, and `run_config` maps them onto the one run record (`RunConfig`).
Everything is checked there: a value out of range is a `ConfigError` naming
the flag, refused before anything starts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pvfh_swarm.argv import MAX_LEASE_MS, MIN_LEASE_MS
from pvfh_swarm.config.faults import FaultPlan, KillPlan
from pvfh_swarm.config.policies import BUILTIN_POLICIES
from pvfh_swarm.config.record import DEFAULT_STEP_DEADLINE_S, RunConfig

Scenario = Annotated[str, typer.Option(help="Shipped scenario name (sec3, sim1, sim2) or a TOML path.")]
Robots = Annotated[int | None, typer.Option(help="Number of robots, ids 0..N-1 (default: the scenario's).")]
Policy = Annotated[
    str | None,
    typer.Option(
        help=f"Obstacle-avoidance policy of every robot: {', '.join(BUILTIN_POLICIES)}, or an installed plugin's"
        " name (default: pvfh, or the scenario's \\[\\[groups]])."  # rich would take [groups] for markup
    ),
]
PolicyMap = Annotated[
    str | None,
    typer.Option(
        help="A mixed swarm: a policy per group of robots, IDS=POLICY,... e.g. 0-4=pvfh,5-9=stress"
        " (every robot in one group; instead of --policy)."
    ),
]
Seed = Annotated[int, typer.Option(help="Run seed (pvfh-orchestrate --runs K: run k uses seed + k).")]
MaxSteps = Annotated[int | None, typer.Option(help="Step cap (default: the scenario's).")]
Param = Annotated[
    list[str] | None,
    typer.Option("--set", help="Scenario override section.key=value (TOML value), repeatable."),
]
StepDeadline = Annotated[
    float, typer.Option(help="Seconds the world waits for each live agent's command a step, anew after each answer.")
]
StepPeriod = Annotated[
    float | None,
    typer.Option(help="Least seconds between two steps (default 0; pvfh-orchestrate --view: 0.1, a watchable pace)."),
]
Kill = Annotated[
    list[str] | None,
    typer.Option(
        help="Fault injection: lose robot ROBOT (or the world: 'world') at step STEP, as ROBOT@STEP; repeatable."
    ),
]
Chaos = Annotated[
    float, typer.Option(help="Fault injection: each step, lose each live robot with this probability (seeded).")
]
Respawn = Annotated[
    bool, typer.Option(help="A replacement for every robot lost on purpose, waited for at the next step.")
]
LeaseMs = Annotated[
    int | None,
    typer.Option(
        help="Zenoh lease (ms) of the world's sessions; short detects cut links fast. Also the world's grace for a"
        " robot whose token goes (a failover): back within it, missing no step, it is not lost."
    ),
]
Secure = Annotated[
    bool,
    typer.Option(help="Zenoh user/password authentication and per-robot access control (docs/SECURITY.md)."),
]
CredentialsDir = Annotated[
    Path | None,
    typer.Option(help="With --secure: the credentials folder (router.dict, <user>.password)."),
]


def check_lease_ms(lease_ms: int | None) -> int | None:
    """`lease_ms` if it is None or in [MIN_LEASE_MS, MAX_LEASE_MS], else ValueError naming the flag."""
    if lease_ms is not None and not MIN_LEASE_MS <= lease_ms <= MAX_LEASE_MS:
        raise ValueError(f"--lease-ms {lease_ms}: expected milliseconds in [{MIN_LEASE_MS}, {MAX_LEASE_MS}]")
    return lease_ms


def fault_plan(kills: list[str] | None, chaos: float, respawn: bool) -> FaultPlan:
    """`--kill`, `--chaos` and `--respawn` as a fault plan (ConfigError naming the flag)."""
    return FaultPlan(tuple(KillPlan.parse(k) for k in kills or ()), chaos, respawn)


def run_config(
    *,
    scenario: str,
    robots: int | None,
    policy: str | None,
    seed: int,
    max_steps: int | None,
    param: list[str] | None,
    kill: list[str] | None = None,
    chaos: float = 0.0,
    respawn: bool = False,
    step_deadline: float = DEFAULT_STEP_DEADLINE_S,
    step_period: float | None = None,
    run_id: str = "run",
    policy_map: str | None = None,
) -> RunConfig:
    """The run record of these flags, every one checked.

    Raises:
        ValueError: naming the flag, file, field or override (ConfigError and InvalidKey are ValueErrors).
    """
    return RunConfig.from_scenario(
        scenario,
        run_id=run_id,
        robots=robots,
        policy=policy,
        seed=seed,
        max_steps=max_steps,
        overrides=list(param or ()),
        faults=fault_plan(kill, chaos, respawn),
        step_deadline_s=step_deadline,
        step_period_s=0.0 if step_period is None else step_period,
        policy_map=policy_map,
    )
