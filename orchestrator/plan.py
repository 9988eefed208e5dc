"""From `pvfh-orchestrate`'s flags to the runs it will do: everything checked before anything starts.

`prepare` refuses (ValueError naming the flag, file or field) every input the
runtime cannot serve: the scenario and its parameters (the config layer checks
types, ranges and sizes against what the protocol and memory can carry), the
policy, the fault plan, flag combinations, run ids, an `--out` that cannot be
written or already holds a run of the same id (unless `--overwrite`), and a
`--listen` endpoint already taken. It creates nothing: a refused command
leaves no folder and no file behind.

Off loopback the bus is authenticated by default: a world listening on
anything but a loopback address runs `--secure` unless `--insecure` is given.
"""

from __future__ import annotations

import errno
import ipaddress
import os
import socket
from dataclasses import dataclass, field, fields
from pathlib import Path

from pvfh_swarm import commands, runflags
from pvfh_swarm.agent.policies import check_policy
from pvfh_swarm.argv import HOST_PORT_PROTOCOLS, endpoint_problem
from pvfh_swarm.config.record import DEFAULT_STEP_DEADLINE_S, RunConfig, scenario_of
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.runs import InProc, Transport, Zenoh
from pvfh_swarm.orchestrator.sites import MAX_SITES
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import SEED_LIMIT

MAX_RUNS = 100_000
"""Most runs one command does."""
VIEW_STEP_PERIOD_S = 0.1
"""With `--view` and no `--step-period`: 10 steps a second, a pace a person can follow."""


@dataclass(frozen=True)
class Flags:
    """`pvfh-orchestrate`'s flags, as parsed (names as the command's parameters)."""

    scenario: str = "sim2"
    robots: int | None = None
    policy: str | None = None
    policy_map: str | None = None
    seed: int = 1
    runs: int = 1
    max_steps: int | None = None
    out: Path = Path("runs")
    inproc: bool = False
    param: list[str] | None = None
    step_deadline: float = DEFAULT_STEP_DEADLINE_S
    step_period: float | None = None
    view: int | None = None
    view_wait: float = 60.0
    listen: str | None = None
    kill: list[str] | None = None
    chaos: float = 0.0
    respawn: bool = False
    external_agents: int = 0
    sites: int = 1
    run_id: str | None = None
    lease_ms: int | None = None
    secure: bool = False
    insecure: bool = False
    credentials_dir: Path | None = None
    overwrite: bool = False

    @classmethod
    def of(cls, options: dict[str, object]) -> Flags:
        """The flags among a command's parsed `options` (its other parameters are left out)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in options.items() if k in names})  # type: ignore[arg-type]


@dataclass(frozen=True)
class Plan:
    """What `pvfh-orchestrate` will do, every part of it checked."""

    base: RunConfig
    """Run 0's record (its id stands in until the run starts); run k has seed + k and its own id."""
    scenario: Scenario
    transport: Transport
    run_ids: tuple[str | None, ...]
    """Each run's id, None where it is made when the run starts (scenario-policy-s<seed>-<time>)."""
    notes: list[str] = field(default_factory=list)
    """Lines to tell the user before starting (e.g. that --secure was turned on)."""

    def config(self, k: int, run_id: str) -> RunConfig:
        """Run `k`'s record: seed + k, id `run_id`."""
        return self.base.replace(run_id=run_id, seed=self.base.seed + k)


def prepare(flags: Flags) -> Plan:
    """Check every flag against the scenario and the machine; the runs to do.

    Raises:
        ValueError: naming the flag, file or field that is wrong (ConfigError and InvalidKey are ValueErrors).
    """
    if flags.policy is not None:
        check_policy(flags.policy)
    if not 1 <= flags.runs <= MAX_RUNS:
        raise ValueError(f"--runs {flags.runs}: expected 1..{MAX_RUNS}")
    if not isinstance(flags.seed, int) or not 0 <= flags.seed <= SEED_LIMIT - flags.runs:
        runs = " (with --runs)" if flags.runs > 1 else ""
        raise ValueError(f"--seed {flags.seed}: expected an integer in [0, {SEED_LIMIT - flags.runs}]{runs}")
    period = flags.step_period
    if period is None:
        period = VIEW_STEP_PERIOD_S if flags.view is not None else 0.0
    base = runflags.run_config(
        scenario=flags.scenario, robots=flags.robots, policy=flags.policy, seed=flags.seed, max_steps=flags.max_steps,
        param=flags.param, kill=flags.kill, chaos=flags.chaos, respawn=flags.respawn,
        step_deadline=flags.step_deadline, step_period=period, policy_map=flags.policy_map,
    )  # fmt: skip
    for group in base.mix:
        check_policy(group.policy, "--policy-map" if flags.policy_map is not None else f"groups ({group.name})")
    _check_runtime(flags, base)
    notes: list[str] = []
    secure = _secure(flags, notes)
    run_ids: tuple[str | None, ...]
    if flags.run_id is None:
        run_ids = (None,) * flags.runs
    else:
        run_ids = tuple(flags.run_id if flags.runs == 1 else f"{flags.run_id}-{k}" for k in range(flags.runs))
        for rid in run_ids:
            keys.check_run_id(rid)  # type: ignore[arg-type]
    check_out(flags.out, [r for r in run_ids if r is not None], flags.overwrite)
    if flags.listen is not None and not flags.inproc:
        check_listen(flags.listen)
    transport: Transport = InProc()
    if not flags.inproc:
        transport = Zenoh(
            flags.listen, flags.lease_ms, secure, flags.credentials_dir, flags.external_agents, flags.sites
        )
    return Plan(base, scenario_of(base), transport, run_ids, notes)


def _check_runtime(flags: Flags, base: RunConfig) -> None:
    """Refuse flag values and combinations the runtime cannot serve."""
    robots = base.robots
    if not 0 <= flags.external_agents <= robots:
        raise ValueError(f"--external-agents {flags.external_agents}: expected 0..{robots} (the robot count)")
    if not 1 <= flags.sites <= min(MAX_SITES, robots):
        raise ValueError(f"--sites {flags.sites}: expected 1..{min(MAX_SITES, robots)} (at most one site a robot)")
    if flags.external_agents and base.faults.chaos_rate:
        raise ValueError("--chaos needs every agent started here (not with --external-agents)")
    for plan in base.faults.kills:
        if plan.robot >= robots - flags.external_agents:
            raise ValueError(f"--kill {plan.flag()}: robot {plan.robot}'s agent runs elsewhere (--external-agents)")
    remote_only = {
        "--external-agents": bool(flags.external_agents),
        "--sites": flags.sites != 1,
        "--secure": flags.secure,
        "--insecure": flags.insecure,
        "--lease-ms": flags.lease_ms is not None,
        "--listen": flags.listen is not None,
        "--credentials-dir": flags.credentials_dir is not None,
    }
    given = [name for name, on in remote_only.items() if on]
    if flags.inproc and given:
        raise ValueError(f"{', '.join(given)}: need the distributed runtime (not --inproc)")
    runflags.check_lease_ms(flags.lease_ms)
    if not flags.view_wait >= 0.0:  # nan too
        raise ValueError(f"--view-wait {flags.view_wait}: expected seconds, at least 0 (0: no wait)")
    if flags.secure and flags.insecure:
        raise ValueError("--secure and --insecure: choose one")
    if flags.credentials_dir is not None and not _secure(flags, []):  # asked for, or on by itself off loopback
        raise ValueError("--credentials-dir is only used with --secure")


def _secure(flags: Flags, notes: list[str]) -> bool:
    """Whether the run is secure: asked for, or on by default when the world listens off loopback."""
    if flags.secure or flags.inproc or flags.listen is None:
        return flags.secure
    if endpoint_is_loopback(flags.listen) or flags.insecure:
        return False
    notes.append(f"--listen {flags.listen} is not loopback: --secure is on (give --insecure to turn it off)")
    return True


def endpoint_is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint (tcp/HOST:PORT, udp/..., ...) listens on a loopback address only."""
    host = _host_port(endpoint)[0]
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a name, or 0.0.0.0-like wildcards are not loopback


def _host_port(endpoint: str) -> tuple[str, int]:
    """The HOST and PORT of the orchestrator's `--listen` (the agents and sites connect to that port).

    The address is checked as every command checks one (`argv.endpoint_problem`), as an
    endpoint to connect to (its port in 1..65535: port 0 would leave the agents nowhere to
    connect), and it must be HOST:PORT (tcp, udp, tls, quic or ws).
    """
    proto = endpoint.partition("/")[0]
    problem = endpoint_problem(endpoint, listen=False)
    if problem is None and proto not in HOST_PORT_PROTOCOLS:
        problem = f"expected a HOST:PORT endpoint ({', '.join(HOST_PORT_PROTOCOLS)}), e.g. tcp/127.0.0.1:7447"
    if problem is not None:
        raise ValueError(f"--listen {keys.shown(endpoint)}: {problem}")
    host, _, port = endpoint.split("#", 1)[0].split("?", 1)[0].partition("/")[2].rpartition(":")
    return host, int(port)


def check_listen(endpoint: str) -> None:
    """Refuse a tcp `--listen` endpoint that another process already holds.

    Raises:
        ValueError: naming the endpoint.
    """
    host, port = _host_port(endpoint)
    if not endpoint.startswith("tcp/"):
        return
    family = socket.AF_INET6 if host.startswith("[") else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the router does: TIME_WAIT is no reason
        try:
            sock.bind((host.strip("[]"), port))
        except OSError as exc:
            why = "in use by another process" if exc.errno == errno.EADDRINUSE else exc.strerror
            raise ValueError(f"--listen {endpoint}: cannot listen there ({why})") from None


def check_out(out: Path, run_ids: list[str], overwrite: bool) -> None:
    """`--out` must be (or be creatable as) a writable folder; a run id already logged there needs `--overwrite`.

    Raises:
        ValueError: naming the folder or the log.
    """
    commands.check_folder(out)
    for rid in run_ids:
        for suffix in (".mcap", ".log"):
            existing = out / f"{rid}{suffix}"
            if os.path.lexists(existing) and not overwrite:  # a dangling symlink is a name taken too
                raise ValueError(f"--run-id {rid}: {existing} exists (give --overwrite to replace it)")
