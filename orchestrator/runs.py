"""What both runners share: the transports, progress callbacks, run ids and the result of a run that did not finish."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import Tick
from pvfh_swarm.world.result import RunResult, reason

OnTick = Callable[[Tick], None]
"""Called with every tick the recorder sees (progress display)."""
HASH_CHARS = 8
"""Hex digits of the hash that stands for names a generated run id cannot hold whole."""


def failed_result(config: RunConfig, scenario: Scenario, why: str, tick: Tick | None = None) -> RunResult:
    """The result of a run that did not finish: `why`, as far as `tick` (the last one seen)."""
    return RunResult(
        run_id=config.run_id,
        scenario=config.scenario,
        policy=config.policy,
        seed=config.seed,
        measure=scenario.measure,
        success=False,
        steps=None,
        robot_steps={},
        final_coverage=tick.coverage if tick is not None else 0.0,
        steps_run=tick.step if tick is not None else 0,
        robots=config.robots,
        failed=reason(why),
    )


def make_run_id(scenario: str, policy: str, seed: int, stamp: str) -> str:
    """A run id that is a valid key segment: scenario-policy-s<seed>-<stamp>, whatever the names.

    Where the names do not fit (long, or characters a key cannot hold) they are cut and a
    hash of them added; the seed and the stamp are always kept whole, so that runs of
    different seeds or times never share an id.
    """
    tail = f"-s{seed}-{stamp}"
    head = f"{scenario}-{policy}"
    budget = keys.MAX_RUN_ID_CHARS - len(tail)
    clean = "".join(c if c.isascii() and (c.isalnum() or c in "-_") else "_" for c in head)
    if clean != head or len(clean) > budget:
        digest = hashlib.sha256(head.encode("utf-8", "surrogatepass")).hexdigest()[:HASH_CHARS]
        clean = f"{clean[: budget - HASH_CHARS - 1]}_{digest}"
    return keys.check_run_id(clean + tail)


@dataclass(frozen=True)
class InProc:
    """Every node of the run in this process, on an in-memory bus in virtual time (no Zenoh)."""

    name: ClassVar[str] = "inproc"


@dataclass(frozen=True)
class Zenoh:
    """The world and one process per robot, over Zenoh.

    Attributes:
        listen: The world router's listen endpoint (default: a free loopback port).
        lease_ms: Zenoh lease for world and agents (short: a cut link is noticed fast).
        secure: User/password authentication and per-robot access control (docs/SECURITY.md).
        credentials_dir: Where secure credentials are generated (default: beside the log).
        boards: Robots (the highest ids) whose agents run elsewhere, e.g. on boards; the
            world waits for them.
        sites: Routers of the run: the world's, and a `pvfh-router` per further site,
            meshed, the robots spread over them (`orchestrator.sites`).
        join_timeout_s: How long the world waits for every robot to join (None: a minute,
            or 0.25 s a robot for big swarms; more for slow boards or a busy machine).
    """

    name: ClassVar[str] = "zenoh"
    listen: str | None = None
    lease_ms: int | None = None
    secure: bool = False
    credentials_dir: Path | None = None
    boards: int = 0
    sites: int = 1
    join_timeout_s: float | None = None


Transport = InProc | Zenoh
"""How a run's nodes reach each other."""
IN_PROCESS = InProc()
"""The default transport."""
LOOPBACK = Zenoh()
"""Zenoh on a free loopback port, insecure, every agent started here."""
