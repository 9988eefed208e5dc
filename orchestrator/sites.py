"""Sites of a distributed run (`pvfh-orchestrate --sites N`): a router per site, meshed, the robots spread over them.

Site 0 is the base station: the world and its embedded router (R0). Sites
1..N-1 each get a `pvfh-router` (a child process, on a free loopback port),
connected to R0 and to every site before it: a full mesh. The robots are
spread over the sites in contiguous blocks (robot r is at site r * N //
robots), and each agent's `--connect` lists its own site's router first,
then the others in site order from there: when its router goes, it fails
over to the next site's. The same layout, on real hosts, is docs/DEPLOY.md's
"Several sites".
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.bus import Bus
from pvfh_swarm.protocol.transports.security import ROUTER_USER_PREFIX, Credentials

MAX_SITES = 64
"""Most sites one run has (each is a router process on this machine)."""
ROUTERS_UP_S = 30.0
"""How long the site routers get to come up and mesh with the world's."""


def site_name(site: int) -> str:
    """The router name of site `site` (1..N-1; site 0 is the world's router)."""
    return f"site{site}"


def router_users(sites: int) -> list[str]:
    """The credentials' user names of the site routers (`router-site1`, ...)."""
    return [f"{ROUTER_USER_PREFIX}{site_name(k)}" for k in range(1, sites)]


def site_of(robot: int, robots: int, sites: int) -> int:
    """The site robot `robot` is at: contiguous blocks, as even as they divide."""
    return robot * sites // robots


@dataclass(frozen=True)
class Sites:
    """The endpoints of a run's sites: `endpoints[0]` the world's router, `endpoints[k]` site k's."""

    endpoints: tuple[str, ...]

    @property
    def count(self) -> int:
        """Number of sites."""
        return len(self.endpoints)

    def connect(self, robot: int, robots: int) -> str:
        """Robot `robot`'s `--connect`: its site's router first, then the next sites' in turn."""
        own = site_of(robot, robots, self.count)
        order = [self.endpoints[(own + k) % self.count] for k in range(self.count)]
        return ",".join(order)

    def router_argv(self, site: int, run: str, lease_ms: int | None, creds: Credentials | None) -> list[str]:
        """Site `site`'s router: its endpoint, meshed with the world's and every earlier site's."""
        argv = [sys.executable, "-m", "pvfh_swarm.protocol.transports.router", "--name", site_name(site)]
        argv += [f"--run-id={run}", "--listen", self.endpoints[site], "--connect", ",".join(self.endpoints[:site])]
        if lease_ms is not None:
            argv += ["--lease-ms", str(lease_ms)]
        if creds is not None:
            argv += ["--secure", "--credentials-dir", str(creds.directory)]
        return argv


def make_sites(world_endpoint: str, sites: int, free_port: Callable[[], int]) -> Sites:
    """`sites` sites: the world's router, then a free loopback port for each site router."""
    return Sites((world_endpoint, *(f"tcp/127.0.0.1:{free_port()}" for _ in range(1, sites))))


def wait_routers(bus: Bus, run: str, sites: int, gave_up: Callable[[], bool]) -> bool:
    """Wait until every site router's token is seen on `bus` (each has meshed with the world's router)."""
    seen: set[str] = set()
    cond = threading.Condition()

    def on_join(key: str) -> None:
        with cond:
            seen.add(key)
            cond.notify_all()

    handle = bus.watch_tokens(keys.alive_routers(run), on_join, lambda _k: None)
    wanted = {keys.alive_router(run, site_name(k)) for k in range(1, sites)}
    deadline = time.monotonic() + ROUTERS_UP_S
    try:
        with cond:
            while not wanted <= seen and time.monotonic() < deadline and not gave_up():
                cond.wait(0.05)
            return wanted <= seen
    finally:
        handle.close()
