"""`pvfh-orchestrate`: run a scenario with N robots, distributed or in one process.

Thin: parse flags, build the run records, call the one runner
(`orchestrator.runner.run`) per run, print the summary.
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

from pvfh_swarm import commands, logs, runflags
from pvfh_swarm.argv import FOREVER_S
from pvfh_swarm.config.record import DEFAULT_STEP_DEADLINE_S, RunConfig
from pvfh_swarm.orchestrator.plan import Flags, Plan, prepare
from pvfh_swarm.orchestrator.runs import OnTick, failed_result, make_run_id
from pvfh_swarm.protocol.messages import Tick
from pvfh_swarm.world.result import RunResult, as_dict, format_result

if TYPE_CHECKING:
    from pvfh_swarm.config.scenario import Scenario
    from pvfh_swarm.orchestrator.view.live import LiveView

app = typer.Typer(add_completion=False, no_args_is_help=False, help=__doc__)

VIEW_PORT = 8765
"""The Foxglove WebSocket port of a bare `--view` (as `orchestrator.view.live.DEFAULT_PORT`)."""


def _stamp() -> str:
    """Now, UTC, to the millisecond: one reading of the clock (two could straddle a second)."""
    ns = time.time_ns()
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime(ns // 1_000_000_000)) + f"{ns % 1_000_000_000 // 1_000_000:03d}"


# The command's own options; those that define a run (and secure its router) are declared once in
# `pvfh_swarm.runflags`, shared with pvfh-world.
_Runs = Annotated[int, typer.Option(help="Number of runs.")]
_Out = Annotated[Path, typer.Option(help="Folder for the MCAP logs (one per run).")]
_Inproc = Annotated[bool, typer.Option("--inproc", help="Run everything in this process (no Zenoh).")]
_Listen = Annotated[
    str | None,
    typer.Option(help="Endpoint the world's embedded router listens on (default: a free loopback port)."),
]
_ExternalAgents = Annotated[
    int, typer.Option(help="Wait for this many agents (the highest ids) started elsewhere, e.g. on boards.", min=0)
]
_Sites = Annotated[
    int,
    typer.Option(
        help="Sites: the world's router and a pvfh-router per further site, meshed, the robots spread over them "
        "(docs/DEPLOY.md)."
    ),
]
_RunId = Annotated[
    str | None,
    typer.Option(help="Run id (keys and log name); default scenario-policy-s<seed>-<time>; -<k> added per run."),
]
_Insecure = Annotated[bool, typer.Option(help="Run without authentication although the world listens off loopback.")]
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
    typer.Option(
        help="With --view: seconds to wait for a Foxglove client before the run starts (0: none; inf, or 1e9 "
        "and more: until one comes)."
    ),
]
_JsonOut = Annotated[bool, typer.Option("--json", help="Print the results as JSON lines.")]
_Progress = Annotated[bool, typer.Option(help="Show a progress bar.")]


@app.command()
def orchestrate(
    robots: runflags.Robots = None,
    policy: runflags.Policy = None,
    policy_map: runflags.PolicyMap = None,
    scenario: runflags.Scenario = "sim2",
    seed: runflags.Seed = 1,
    runs: _Runs = 1,
    max_steps: runflags.MaxSteps = None,
    out: _Out = Path("runs"),
    inproc: _Inproc = False,
    param: runflags.Param = None,
    step_deadline: runflags.StepDeadline = DEFAULT_STEP_DEADLINE_S,
    listen: _Listen = None,
    kill: runflags.Kill = None,
    chaos: runflags.Chaos = 0.0,
    respawn: runflags.Respawn = False,
    external_agents: _ExternalAgents = 0,
    sites: _Sites = 1,
    run_id: _RunId = None,
    lease_ms: runflags.LeaseMs = None,
    secure: runflags.Secure = False,
    insecure: _Insecure = False,
    credentials_dir: runflags.CredentialsDir = None,
    overwrite: _Overwrite = False,
    view: _View = None,
    view_wait: _ViewWait = 60.0,
    step_period: runflags.StepPeriod = None,
    json_out: _JsonOut = False,
    progress: _Progress = True,
    log_level: commands.LogLevelOption = "warning",
    version: commands.VersionOption = False,
) -> None:
    """Run a scenario: the world and one process per robot (or --inproc), logged to MCAP."""
    console = Console(stderr=True)
    flags = Flags.of(locals())
    plan = _plan_or_exit(flags, log_level)
    live = _start_view(plan.scenario, view, view_wait)
    _make_out(flags.out, live)
    failed = False
    try:
        for k, rid in enumerate(plan.run_ids):
            seed_k = plan.base.seed + k
            config = plan.config(k, rid or make_run_id(plan.base.scenario, plan.base.policy, seed_k, _stamp()))
            result = _one_run(config, flags, plan, live, progress=_progress(console, progress, config))
            failed = failed or result.failed is not None
            _print_result(result, plan, json_out)
    finally:
        if live is not None:
            live.close()
    if failed:
        raise typer.Exit(1)


def _print_result(result: RunResult, plan: Plan, json_out: bool) -> None:
    if json_out:
        row = as_dict(result)
        row.update(row.pop("timings"))  # join_s, stepping_s, wall_s at the top level
        print(json.dumps(row), flush=True)
    else:
        print(format_result(result, plan.scenario.coverage.target_ratio) + f"  [log {result.log}]", flush=True)


def _plan_or_exit(flags: Flags, log_level: str) -> Plan:
    """Every flag checked, or exit 2 with one line naming what was wrong."""
    try:
        logs.configure("orchestrator", commands.check_log_level(log_level))
        plan = prepare(flags)
    except ValueError as exc:  # ConfigError, InvalidKey
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    for note in plan.notes:
        print(f"note: {note}", file=sys.stderr)
    return plan


def _make_out(out: Path, live: LiveView | None) -> None:
    """The --out folder, made last (after every check and the view's port), or exit 2."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        if live is not None:
            live.close()
        print(f"error: --out {out}: {exc.strerror or exc}", file=sys.stderr)
        raise typer.Exit(2) from None


def _one_run(config: RunConfig, flags: Flags, plan: Plan, live: LiveView | None, progress: _progress) -> RunResult:
    """One run through the one runner, logged into --out, mirrored to the live view if there is one."""
    from pvfh_swarm.orchestrator.runner import LogExists, log_path, run

    if live is not None:
        live.begin_run()
    with progress as on_tick:
        try:
            return run(config, plan.transport, flags.out, live.on_message if live else None, on_tick, flags.overwrite)
        except LogExists as exc:  # a run of the same id started since the check
            return failed_result(config, plan.scenario, f"not started: {exc}")
        except OSError as exc:  # a full disk, a folder gone: the log cannot be made
            why = f"the log {log_path(config, flags.out)} cannot be written: {exc.strerror or exc}"
            return failed_result(config, plan.scenario, why)


def _start_view(scenario: Scenario, port: int | None, wait_s: float) -> LiveView | None:
    """The live view on `port` (None: no view), having waited up to `wait_s` for a client; exit 2 naming
    the extra if foxglove-sdk is missing."""
    if port is None:
        return None
    from pvfh_swarm.orchestrator.view.channels import layout_path
    from pvfh_swarm.orchestrator.view.live import LiveView, ViewUnavailable

    try:
        live = LiveView(scenario, port)
    except ViewUnavailable as exc:
        print(f"error: --view: {exc}", file=sys.stderr)
        raise typer.Exit(2) from None
    print(f"Foxglove live view: {live.url}", file=sys.stderr)
    print(f"  (WebSocket {live.ws_url}; layout {layout_path()})", file=sys.stderr, flush=True)
    if wait_s >= FOREVER_S:
        print(f"waiting for a Foxglove client, for as long as it takes (--view-wait {wait_s:g})", file=sys.stderr)
        live.subscriptions.wait(lambda subs: subs.count > 0, None)
    elif wait_s > 0:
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

    def __init__(self, console: Console, enabled: bool, spec: RunConfig) -> None:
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
