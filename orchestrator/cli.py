"""`pvfh-orchestrate`: run a scenario with N robots, distributed or in one process.

Thin: parse flags, build the run specs, call one function per run, print the
summary. The work is in `orchestrator.inproc` and `orchestrator.distributed`.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

from pvfh_swarm import commands, logs
from pvfh_swarm.config.policies import BUILTIN_POLICIES
from pvfh_swarm.orchestrator.plan import Flags, Plan, prepare
from pvfh_swarm.orchestrator.runspec import DEFAULT_STEP_DEADLINE_S, OnTick, RunSpec, make_run_id
from pvfh_swarm.protocol.messages import Tick
from pvfh_swarm.world.result import format_result

if TYPE_CHECKING:
    from pvfh_swarm.config.scenario import Scenario
    from pvfh_swarm.orchestrator.view import LiveView
    from pvfh_swarm.world.result import RunResult

app = typer.Typer(add_completion=False, no_args_is_help=False, help=__doc__)

VIEW_PORT = 8765
"""The Foxglove WebSocket port of a bare `--view` (as `orchestrator.view.DEFAULT_PORT`)."""


def _stamp() -> str:
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + f"{time.time_ns() % 1_000_000_000 // 1_000_000:03d}"


# The command's options, one alias each, so that its signature reads as a list of names.
_Robots = Annotated[int | None, typer.Option(help="Number of robots (default: the scenario's).", min=1)]
_Policy = Annotated[
    str,
    typer.Option(help=f"Obstacle-avoidance policy: {', '.join(BUILTIN_POLICIES)}, or an installed plugin's name."),
]
_Scenario = Annotated[str, typer.Option(help="Shipped scenario name (sec3, sim1, sim2) or a TOML path.")]
_Seed = Annotated[int, typer.Option(help="Run seed; run k of --runs uses seed + k.", min=0)]
_Runs = Annotated[int, typer.Option(help="Number of runs.", min=1)]
_MaxSteps = Annotated[int | None, typer.Option(help="Step cap (default: the scenario's).", min=1)]
_Out = Annotated[Path, typer.Option(help="Folder for the MCAP logs (one per run).")]
_Inproc = Annotated[bool, typer.Option("--inproc", help="Run everything in this process (no Zenoh).")]
_Param = Annotated[
    list[str] | None,
    typer.Option("--set", help="Scenario override section.key=value (TOML value), repeatable."),
]
_StepDeadline = Annotated[
    float, typer.Option(help="Seconds the world waits for every live agent's command each step.", min=0.01)
]
_Listen = Annotated[
    str | None,
    typer.Option(help="Endpoint the world's embedded router listens on (default: a free loopback port)."),
]
_Kill = Annotated[
    list[str] | None,
    typer.Option(help="Fault injection: SIGKILL robot ROBOT (or 'world') at step STEP, as ROBOT@STEP; repeatable."),
]
_Chaos = Annotated[
    float, typer.Option(help="Fault injection: each step, kill each live agent with this probability (seeded).")
]
_Respawn = Annotated[bool, typer.Option(help="Start a replacement process for every killed robot.")]
_ExternalAgents = Annotated[
    int, typer.Option(help="Wait for this many agents (the highest ids) started elsewhere, e.g. on boards.", min=0)
]
_RunId = Annotated[
    str | None,
    typer.Option(help="Run id (keys and log name); default scenario-policy-s<seed>-<time>; -<k> added per run."),
]
_LeaseMs = Annotated[int | None, typer.Option(help="Zenoh lease (ms) for world and agents.", min=100)]
_Secure = Annotated[
    bool,
    typer.Option(
        help="Zenoh user/password authentication and per-robot access control (docs/SECURITY.md); "
        "on by default when --listen is not loopback."
    ),
]
_Insecure = Annotated[bool, typer.Option(help="Run without authentication although the world listens off loopback.")]
_CredentialsDir = Annotated[
    Path | None,
    typer.Option(help="With --secure: where credentials are generated (default OUT/<run>.credentials)."),
]
_Overwrite = Annotated[bool, typer.Option(help="Replace the logs of a --run-id already in --out.")]
_View = Annotated[
    int | None,
    typer.Option(
        "--view",
        metavar="[PORT]",
        help=f"Serve the run live to Foxglove on this port (bare --view: {VIEW_PORT}; 0: any free one); "
        "needs the 'view' extra, see docs/FOXGLOVE.md.",
        min=0,
        max=65535,
    ),
]
_ViewWait = Annotated[
    float,
    typer.Option(help="With --view: seconds to wait for a Foxglove client before the run starts (0: none)."),
]
_StepPeriod = Annotated[
    float | None,
    typer.Option(help="Least seconds between two steps (default 0; with --view 0.1: a watchable pace)."),
]
_JsonOut = Annotated[bool, typer.Option("--json", help="Print the results as JSON lines.")]
_Progress = Annotated[bool, typer.Option(help="Show a progress bar.")]


@app.command()
def orchestrate(
    robots: _Robots = None,
    policy: _Policy = "pvfh",
    scenario: _Scenario = "sim2",
    seed: _Seed = 1,
    runs: _Runs = 1,
    max_steps: _MaxSteps = None,
    out: _Out = Path("runs"),
    inproc: _Inproc = False,
    param: _Param = None,
    step_deadline: _StepDeadline = DEFAULT_STEP_DEADLINE_S,
    listen: _Listen = None,
    kill: _Kill = None,
    chaos: _Chaos = 0.0,
    respawn: _Respawn = False,
    external_agents: _ExternalAgents = 0,
    run_id: _RunId = None,
    lease_ms: _LeaseMs = None,
    secure: _Secure = False,
    insecure: _Insecure = False,
    credentials_dir: _CredentialsDir = None,
    overwrite: _Overwrite = False,
    view: _View = None,
    view_wait: _ViewWait = 60.0,
    step_period: _StepPeriod = None,
    json_out: _JsonOut = False,
    progress: _Progress = True,
    log_level: commands.LogLevelOption = "warning",
    version: commands.VersionOption = False,
) -> None:
    """Run a scenario: the world and one process per robot (or --inproc), logged to MCAP."""
    console = Console(stderr=True)
    flags = Flags(
        scenario=scenario, robots=robots, policy=policy, seed=seed, runs=runs, max_steps=max_steps, out=out,
        inproc=inproc, overrides=tuple(param or ()), step_deadline_s=step_deadline, step_period_s=step_period,
        view=view, listen=listen, kills=tuple(kill or ()), chaos=chaos, respawn=respawn,
        external_agents=external_agents, run_id=run_id, lease_ms=lease_ms, secure=secure, insecure=insecure,
        credentials_dir=credentials_dir, overwrite=overwrite,
    )  # fmt: skip
    plan = _plan_or_exit(flags, log_level)
    live = _start_view(plan.scenario, view, view_wait)
    failed = False
    for k, rid in enumerate(plan.run_ids):
        spec = _run_spec(flags, plan, k, rid)
        path = out / f"{spec.run_id}.mcap"
        result = _one_run(spec, path, flags, plan, live, progress=_progress(console, progress, spec))
        failed = failed or result.failed is not None
        if json_out:
            row = result.as_dict()
            row.update(row.pop("timings"))  # join_s, stepping_s, wall_s at the top level
            print(json.dumps({**row, "log": str(path)}), flush=True)
        else:
            print(format_result(result, plan.scenario.coverage.target_ratio) + f"  [log {path}]", flush=True)
    if live is not None:
        live.close()
    if failed:
        raise typer.Exit(1)


def _plan_or_exit(flags: Flags, log_level: str) -> Plan:
    """Every flag checked and the --out folder made, or exit 2 with one line naming what was wrong."""
    try:
        logs.configure("orchestrator", commands.check_log_level(log_level))
        plan = prepare(flags)
    except ValueError as exc:  # ConfigError, InvalidKey
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    try:
        flags.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"error: --out {flags.out}: {exc.strerror or exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    for note in plan.notes:
        print(f"note: {note}", file=sys.stderr)
    return plan


def _run_spec(flags: Flags, plan: Plan, k: int, run_id: str | None) -> RunSpec:
    """Run `k` of the plan: seed + k, its run id (made from the scenario, policy, seed and time if not given)."""
    seed = flags.seed + k
    return RunSpec(
        run_id=run_id or make_run_id(plan.scenario.name, flags.policy, seed, _stamp()),
        scenario=plan.scenario,
        policy=flags.policy,
        seed=seed,
        max_steps=plan.scenario.max_steps,
        transport="inproc" if flags.inproc else "zenoh",
        overrides=flags.overrides,
        faults=plan.faults,
        step_deadline_s=flags.step_deadline_s,
        step_period_s=plan.step_period_s,
    )


def _one_run(
    spec: RunSpec, path: Path, flags: Flags, plan: Plan, live: LiveView | None, progress: _progress
) -> RunResult:
    """One run, in this process or distributed, logged to `path`, mirrored to the live view if there is one."""
    mirror = None if live is None else live.on_message
    if live is not None:
        live.begin_run()
    with progress as on_tick:
        if flags.inproc:
            from pvfh_swarm.orchestrator.inproc import run_logged

            return run_logged(spec, path, on_tick, view=mirror)
        from pvfh_swarm.orchestrator.distributed import run_distributed

        return run_distributed(spec, path, None, on_tick, flags.external_agents, plan.transport, mirror)


def _start_view(scenario: Scenario, port: int | None, wait_s: float) -> LiveView | None:
    """The live view on `port` (None: no view), having waited up to `wait_s` for a client; exit 2 naming
    the extra if foxglove-sdk is missing."""
    if port is None:
        return None
    from pvfh_swarm.orchestrator.channels import layout_path
    from pvfh_swarm.orchestrator.view import LiveView, ViewUnavailable

    try:
        live = LiveView(scenario, port)
    except ViewUnavailable as exc:
        print(f"error: --view: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    print(f"Foxglove live view: {live.url}", file=sys.stderr)
    print(f"  (WebSocket {live.ws_url}; layout {layout_path()})", file=sys.stderr, flush=True)
    if wait_s > 0:
        print(f"waiting up to {wait_s:g} s for a Foxglove client (--view-wait)", file=sys.stderr)
        live.subscriptions.wait(lambda subs: subs.count > 0, wait_s)
    return live


def optional_port(args: Sequence[str], flag: str = "--view", default: int = VIEW_PORT) -> list[str]:
    """`args` with a bare `flag` (not followed by a port number) given `default` (typer has no optional values)."""
    out = list(args)
    for i, arg in enumerate(out):
        if arg == "--":
            break
        if arg == flag and (i + 1 == len(out) or not out[i + 1].isdigit()):
            out[i] = f"{flag}={default}"
    return out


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


def main(argv: Sequence[str] | None = None) -> None:
    """Console-script entry point."""
    commands.run(app, "pvfh-orchestrate", optional_port(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    main()
