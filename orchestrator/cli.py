"""`pvfh-orchestrate`: run a scenario with N robots, distributed or in one process.

Thin: parse flags, build the run specs, call one function per run, print the
summary. The work is in `orchestrator.inproc` and `orchestrator.distributed`.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

from pvfh_swarm.config.faults import FaultPlan, KillPlan
from pvfh_swarm.config.policies import BUILTIN_POLICIES, check_policy_name
from pvfh_swarm.config.run import load_run_scenario
from pvfh_swarm.orchestrator.distributed import Transport
from pvfh_swarm.orchestrator.runspec import DEFAULT_STEP_DEADLINE_S, OnTick, RunSpec, make_run_id
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import Tick
from pvfh_swarm.world.result import format_result

app = typer.Typer(add_completion=False, no_args_is_help=False, help=__doc__)


MAX_STEP_DEADLINE_S = 3600.0
"""Longest step deadline (an hour: a robot that silent is lost anyway)."""
MAX_LEASE_MS = 3_600_000
"""Longest Zenoh lease (an hour)."""


def _stamp() -> str:
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + f"{time.time_ns() % 1_000_000_000 // 1_000_000:03d}"


@app.command()
def orchestrate(
    robots: Annotated[int | None, typer.Option(help="Number of robots (default: the scenario's).", min=1)] = None,
    policy: Annotated[
        str,
        typer.Option(help=f"Obstacle-avoidance policy: {', '.join(BUILTIN_POLICIES)}, or an installed plugin's name."),
    ] = "pvfh",
    scenario: Annotated[str, typer.Option(help="Shipped scenario name (sec3, sim1, sim2) or a TOML path.")] = "sim2",
    seed: Annotated[int, typer.Option(help="Run seed; run k of --runs uses seed + k.", min=0)] = 1,
    runs: Annotated[int, typer.Option(help="Number of runs.", min=1)] = 1,
    max_steps: Annotated[int | None, typer.Option(help="Step cap (default: the scenario's).", min=1)] = None,
    out: Annotated[Path, typer.Option(help="Folder for the MCAP logs (one per run).")] = Path("runs"),
    inproc: Annotated[bool, typer.Option("--inproc", help="Run everything in this process (no Zenoh).")] = False,
    param: Annotated[
        list[str] | None,
        typer.Option("--set", help="Scenario override section.key=value (TOML value), repeatable."),
    ] = None,
    step_deadline: Annotated[
        float, typer.Option(help="Seconds the world waits for every live agent's command each step.", min=0.01)
    ] = DEFAULT_STEP_DEADLINE_S,
    listen: Annotated[
        str | None,
        typer.Option(help="Endpoint the world's embedded router listens on (default: a free loopback port)."),
    ] = None,
    kill: Annotated[
        list[str] | None,
        typer.Option(help="Fault injection: SIGKILL robot ROBOT (or 'world') at step STEP, as ROBOT@STEP; repeatable."),
    ] = None,
    chaos: Annotated[
        float, typer.Option(help="Fault injection: each step, kill each live agent with this probability (seeded).")
    ] = 0.0,
    respawn: Annotated[bool, typer.Option(help="Start a replacement process for every killed robot.")] = False,
    external_agents: Annotated[
        int, typer.Option(help="Wait for this many agents (the highest ids) started elsewhere, e.g. on boards.", min=0)
    ] = 0,
    run_id: Annotated[
        str | None,
        typer.Option(help="Run id (keys and log name); default scenario-policy-s<seed>-<time>; -<k> added per run."),
    ] = None,
    lease_ms: Annotated[int | None, typer.Option(help="Zenoh lease (ms) for world and agents.", min=100)] = None,
    secure: Annotated[
        bool, typer.Option(help="Zenoh user/password authentication and per-robot access control (docs/SECURITY.md).")
    ] = False,
    credentials_dir: Annotated[
        Path | None,
        typer.Option(help="With --secure: where credentials are generated (default OUT/<run>.credentials)."),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the results as JSON lines.")] = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Run a scenario: the world and one process per robot (or --inproc), logged to MCAP."""
    console = Console(stderr=True)
    overrides = tuple(param or ())
    try:
        check_policy_name(policy)
        scen = load_run_scenario(scenario, overrides, robots, max_steps)
        faults = FaultPlan(tuple(KillPlan.parse(k) for k in kill or ()), chaos, respawn)
        faults.check_robots(scen.robots)
        _check_flags(scen.robots, faults, step_deadline, external_agents, inproc, secure, lease_ms, credentials_dir)
        if run_id is not None:
            keys.check_run_id(run_id if runs == 1 else f"{run_id}-{runs - 1}")
    except ValueError as exc:  # ConfigError, InvalidKey
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        console.print(f"[red]error:[/red] --out {out}: {exc}")
        raise typer.Exit(2) from None
    failed = False
    for k in range(runs):
        run_seed = seed + k
        if run_id is None:
            this_id = make_run_id(scen.name, policy, run_seed, _stamp())
        else:
            this_id = run_id if runs == 1 else f"{run_id}-{k}"
        spec = RunSpec(
            run_id=this_id,
            scenario=scen,
            policy=policy,
            seed=run_seed,
            max_steps=scen.max_steps,
            transport="inproc" if inproc else "zenoh",
            overrides=overrides,
            faults=faults,
            step_deadline_s=step_deadline,
        )
        path = out / f"{spec.run_id}.mcap"
        with _progress(console, progress, spec) as on_tick:
            if inproc:
                from pvfh_swarm.orchestrator.inproc import run_logged

                result = run_logged(spec, path, on_tick)
            else:
                from pvfh_swarm.orchestrator.distributed import run_distributed

                result = run_distributed(
                    spec,
                    path,
                    listen=listen,
                    on_tick=on_tick,
                    external_agents=external_agents,
                    transport=Transport(lease_ms=lease_ms, secure=secure, credentials_dir=credentials_dir),
                )
        failed = failed or result.failed is not None
        if json_out:
            print(json.dumps({**result.as_dict(), "log": str(path)}), flush=True)
        else:
            print(format_result(result, scen.coverage.target_ratio) + f"  [log {path}]", flush=True)
    if failed:
        raise typer.Exit(1)


def _check_flags(
    robots: int,
    faults: FaultPlan,
    step_deadline_s: float,
    external_agents: int,
    inproc: bool,
    secure: bool,
    lease_ms: int | None,
    credentials_dir: Path | None,
) -> None:
    """Refuse flag combinations the runtime cannot serve (ValueError naming the flag)."""
    if not (math.isfinite(step_deadline_s) and 0.01 <= step_deadline_s <= MAX_STEP_DEADLINE_S):
        raise ValueError(f"--step-deadline {step_deadline_s}: expected seconds in [0.01, {MAX_STEP_DEADLINE_S:g}]")
    if not 0 <= external_agents <= robots:
        raise ValueError(f"--external-agents {external_agents}: expected 0..{robots} (the robot count)")
    if external_agents and faults.chaos_rate:
        raise ValueError("--chaos needs every agent started here (not with --external-agents)")
    for plan in faults.kills:
        if plan.robot >= robots - external_agents:
            raise ValueError(f"--kill {plan.flag()}: robot {plan.robot}'s agent runs elsewhere (--external-agents)")
    if inproc and (external_agents or secure or lease_ms):
        raise ValueError("--external-agents, --secure and --lease-ms need the distributed runtime (not --inproc)")
    if lease_ms is not None and not 100 <= lease_ms <= MAX_LEASE_MS:
        raise ValueError(f"--lease-ms {lease_ms}: expected milliseconds in [100, {MAX_LEASE_MS}]")
    if credentials_dir is not None and not secure:
        raise ValueError("--credentials-dir is only used with --secure")


class _progress:
    """Context manager giving an on_step callback that drives a rich progress bar."""

    def __init__(self, console: Console, enabled: bool, spec: RunSpec) -> None:
        self.enabled = enabled and console.is_terminal
        self.spec = spec
        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("step {task.completed:.0f}/{task.total:.0f}"),
            TextColumn("coverage {task.fields[coverage]:.3f}"),
            TimeElapsedColumn(),
            console=console,
            transient=True,
        )
        self.task = TaskID(0)

    def __enter__(self) -> OnTick | None:
        if not self.enabled:
            return None
        self.bar.start()
        self.task = self.bar.add_task(self.spec.run_id, total=self.spec.max_steps, coverage=0.0)

        def on_tick(tick: Tick) -> None:
            self.bar.update(self.task, completed=tick.step, coverage=tick.coverage)

        return on_tick

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self.bar.stop()


def main() -> None:
    """Console-script entry point."""
    app(prog_name="pvfh-orchestrate")


if __name__ == "__main__":
    main()
