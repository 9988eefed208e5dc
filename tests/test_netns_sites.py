"""Three sites on a bridge, each a network namespace: a base station (world + its router R0), two rovers
(a `pvfh-router` each), the robots spread over them; then a rover's router killed, then its cable pulled.

Each site's agents run in the site's namespace and `--connect` their own
router first, then the others' (as `pvfh-orchestrate --sites` spreads them);
the routers mesh over the bridge. Skipped, with the reason, where namespaces
cannot be created. Every namespace, link and address is the test's own
(10.78.0.0/24 on a bridge inside a hub namespace) and is deleted in `finally`.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator

import _mesh as m
import _netns_helpers as nh
import pytest

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.inproc import run_inproc

ROBOTS = 150
"""Robot processes per run, 50 a site (issue 22's number). On the shared 2-core machine each run takes 1-2
minutes; with the machine at a load average of ~90 the agents did not all join within 240 s (60 did)."""
STEPS = 30
KILL_AT = 10
PORT = 7447
PERIOD_S = 0.1
"""A paced run (the result does not depend on it): the kill lands mid-run, not after the end."""
OVERRIDES = ("coverage.target_ratio=0.99",)  # to the cap: no early finish by coverage
RESULT_FIELDS = ("success", "steps", "robot_steps", "final_coverage", "steps_run", "robots_lost")

_why_not = nh.netns_unavailable()
pytestmark = [
    pytest.mark.netns,
    pytest.mark.slow,
    pytest.mark.usefixtures("no_leftover_processes"),
    pytest.mark.timeout(420),
    pytest.mark.skipif(_why_not is not None, reason=f"network namespaces unavailable: {_why_not}"),
]


@pytest.fixture
def sites() -> Iterator[nh.Bridged]:
    topo = nh.Bridged(sites_wanted=3)
    try:
        yield topo.open()
    finally:
        topo.close()
        assert topo.leftovers() == [], "namespaces left behind"


@pytest.fixture
def procs() -> Iterator[m.Procs]:
    p = m.Procs()
    try:
        yield p
    finally:
        p.close()


def site_of(robot: int) -> int:
    """Blocks, as `orchestrator/sites.py` spreads them: robot r at site r * 3 // ROBOTS."""
    return robot * 3 // ROBOTS


def start_mesh(procs: m.Procs, topo: nh.Bridged, run: str) -> tuple[str, nh.Lines]:
    """World + R0 at site 0, a router at sites 1 and 2, an observer on R0, every agent; site 2's router's id."""
    eps = [f"tcp/{s.address}:{PORT}" for s in topo.sites]
    base, s1, s2 = topo.sites
    m.start_world(
        procs, run, ROBOTS, STEPS, f"tcp/0.0.0.0:{PORT}", base.netns,
        "--step-period", str(PERIOD_S), "--join-timeout", "240",
    )  # fmt: skip
    m.start_router(procs, "site1", run, f"tcp/0.0.0.0:{PORT}", [eps[0]], s1.netns)
    site2 = m.start_router(procs, "site2", run, f"tcp/0.0.0.0:{PORT}", [eps[0], eps[1]], s2.netns)
    observer = m.start_observer(procs, run, f"tcp/127.0.0.1:{PORT}", base.netns)
    for robot in range(ROBOTS):
        site = site_of(robot)
        connect = [eps[(site + k) % 3] for k in range(3)]  # its own router first, then the next sites'
        m.start_agent(procs, robot, run, connect, topo.sites[site].netns, "--join-timeout", "240")
    return site2, observer


def through(procs: m.Procs, zid: str) -> set[int]:
    """The robots whose session opened through router `zid` (each agent logs its router at the start).

    Mostly its own site's; but an agent whose own router was slow to answer at its start (a loaded
    machine) opened through the next one on its list, and another site's robot may be among them."""
    return {r for r in range(ROBOTS) if f"session open through router {zid}" in procs.err[f"agent{r}"].text()}


def inproc_result(run: str) -> dict[str, object]:
    config = RunConfig.from_scenario(
        "sim2", run_id=run, robots=ROBOTS, max_steps=STEPS, overrides=OVERRIDES, step_period_s=PERIOD_S
    )
    result = run_inproc(config)
    return {f: (list(getattr(result, f)) if f == "robots_lost" else getattr(result, f)) for f in RESULT_FIELDS}


def missed(observer: nh.Lines) -> list[int]:
    return [int(ln.split()[2]) for ln in observer.lines if ln.startswith("event deadline_missed ")]


def test_three_sites_run_as_one_process_would(sites: nh.Bridged, procs: m.Procs) -> None:
    run = "sites3"
    _, observer = start_mesh(procs, sites, run)
    result = m.world_result(procs, 300)
    joined = {int(ln.split()[2]) for ln in observer.lines if ln.startswith("event robot_joined ")}
    assert joined == set(range(ROBOTS))
    assert result["failed"] is None and result["missed_deadlines"] == 0 and missed(observer) == [], result
    assert {f: result[f] for f in RESULT_FIELDS} == inproc_result(run)


def test_a_rovers_router_killed_its_robots_fail_over(sites: nh.Bridged, procs: m.Procs) -> None:
    """SIGKILL of site 2's router at step 10: its robots come back through another site within the grace
    (one lease), or are lost; nobody else misses a deadline, and the run finishes."""
    run = "sites3-kill"
    site2, observer = start_mesh(procs, sites, run)
    m.wait_step(procs, observer, KILL_AT, 300)
    behind = through(procs, site2)  # mostly site 2's robots (see `through`)
    procs.procs["site2"].kill()  # by its pid: `ip netns exec` execs the router
    result = m.world_result(procs, 240)
    assert result["failed"] is None and result["steps_run"] == STEPS, result
    assert len(behind) >= ROBOTS // 6, behind  # at least half of site 2's own robots were through it
    world_log = procs.err["world"].text()
    lost = set(result["robots_lost"])  # type: ignore[call-overload]
    # The log says what happened: whose token went (the robots whose session was through its router),
    # and of those, who came back within the grace and who was lost.
    went = {r for r in range(ROBOTS) if f"robot {r}'s token went at step" in world_log}
    back = {r for r in range(ROBOTS) if f"robot {r} reconnected at step" in world_log}
    # Not every one: a robot whose new route (through another site) reaches the world before the loss
    # of the old one never leaves (a fresh-clone CI run under load: 24 of the 50 behind it).
    assert went and went <= behind, (sorted(went - behind), world_log[-3000:])
    assert back | lost == went and not back & lost, world_log[-3000:]
    assert back, "no robot failed over within the grace"
    assert [r for r in missed(observer) if r not in behind] == [], observer.text()[-3000:]


def test_a_rovers_cable_pulled_costs_only_its_robots(sites: nh.Bridged, procs: m.Procs) -> None:
    """`ip link set down` on site 2's link at step 10: its robots still reach their router, which reaches
    no one; after one lease the world has no token of theirs, they are lost, the others go on."""
    run = "sites3-cut"
    site2, observer = start_mesh(procs, sites, run)
    m.wait_step(procs, observer, KILL_AT, 300)
    sites.sites[2].cut()
    result = m.world_result(procs, 240)
    # site 2's robots (cut off whichever router they opened through) and any other site's that opened
    # through site 2's router (see `through`)
    behind = {r for r in range(ROBOTS) if site_of(r) == 2} | through(procs, site2)
    assert result["failed"] is None and result["steps_run"] == STEPS, result
    assert set(result["robots_lost"]) == behind, result  # type: ignore[call-overload]
    world_log = procs.err["world"].text()
    for r in behind:
        assert f"robot {r} lost at step" in world_log, r
    assert [r for r in missed(observer) if r not in behind] == [], observer.text()[-3000:]


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
