"""Repeated drop lines are rate-limited: a burst an interval, then one line counting what was left out."""

from __future__ import annotations

import logging
from collections.abc import Callable

import pytest

from pvfh_swarm.agent.node import AgentNode
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.logs import RateLimitedLog
from pvfh_swarm.protocol import codec, keys
from pvfh_swarm.protocol.messages import RunInfo
from pvfh_swarm.protocol.transports.memory import InMemoryNetwork
from pvfh_swarm.world.node import WorldNode

FLOOD = 5000


def test_a_flood_is_a_burst_an_interval_and_a_count_of_the_rest(caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    log = RateLimitedLog(
        logging.getLogger("pvfh_swarm.test"), logging.WARNING, lambda: now[0], burst=3, interval_s=10.0
    )
    with caplog.at_level(logging.INFO, logger="pvfh_swarm.test"):
        for i in range(1000):
            log.log("dropped message %d", i)
        now[0] = 9.9
        log.log("dropped message late")  # still the first interval: counted
        now[0] = 10.0
        log.log("dropped message next")
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [
        "dropped message 0",
        "dropped message 1",
        "dropped message 2",
        "(998 more lines like the last were left out in 10 s)",
        "dropped message next",
    ]
    assert all(r.levelno == logging.WARNING for r in caplog.records)
    assert log.suppressed_total == 998


def test_a_garbage_flood_on_a_run_is_a_burst_of_lines_and_a_count(
    caplog: pytest.LogCaptureFixture, make_config: Callable[..., RunConfig]
) -> None:
    """Garbage on a robot's feedback key and the world's command keys, 5000 payloads each, in a real run.

    Before, every payload was one log line (22 MB of log text in 6 s over Zenoh); now each node writes
    at most a burst an interval and, at its end, one line counting the rest. The run is unchanged.
    """
    config = make_config("sim2", robots=2, max_steps=10, seed=3)
    net = InMemoryNetwork(virtual_time=True)
    world_bus, hostile = net.bus(), net.bus()
    world = WorldNode(world_bus, config)
    buses = [net.bus() for _ in range(config.robots)]
    agents = [AgentNode(bus, config.run_id, r, on_stop=bus.close) for r, bus in enumerate(buses)]
    flooded: list[int] = []

    def flood(_key: str, payload: bytes) -> None:
        if not flooded:
            flooded.append(codec.TICK.decode(payload).step)
            for _ in range(FLOOD):
                hostile.publish(keys.contact(config.run_id, 0), b"\xc1garbage")
                hostile.publish(keys.pose(config.run_id, 1), b"\xc1garbage")

    hostile.subscribe(keys.tick(config.run_id), flood)
    with caplog.at_level(logging.INFO, logger="pvfh_swarm"):
        world.open()
        for agent in agents:
            agent.start()
        net.run(until=lambda: world.done.is_set() and all(a.stopped.is_set() for a in agents), max_virtual_s=60)
    assert world.result is not None and world.result.steps_run == 10 and not world.result.robots_lost
    assert flooded and world.dropped == FLOOD
    for logger, level in (("pvfh_swarm.world", logging.WARNING), ("pvfh_swarm.agent", logging.INFO)):
        lines = [r for r in caplog.records if r.name == logger and "dropped message" in r.getMessage()]
        counts = [r.getMessage() for r in caplog.records if r.name == logger and "were left out" in r.getMessage()]
        assert len(lines) == 10 and all(r.levelno == level for r in lines), logger
        assert counts == [f"({FLOOD - 10} more lines like the last were left out in 10 s)"], logger
    for bus in [*buses, world_bus, hostile]:
        bus.close()


def test_a_run_info_whose_scenario_is_nested_too_deep_stops_the_agent_not_its_callback(
    make_config: Callable[..., RunConfig],
) -> None:
    """A forged RunInfo on the bus (any peer may serve world/run) whose scenario nests arrays 600 deep: the
    agent stops, 'unusable RunInfo', exit 2; tomllib's RecursionError used to escape its query callback."""
    import msgspec

    config = make_config("sim2", robots=1, max_steps=5)
    forged = msgspec.structs.replace(config, scenario_toml=config.scenario_toml + "z = " + "[" * 600 + "]" * 600)
    net = InMemoryNetwork(virtual_time=True)
    world_bus, bus = net.bus(), net.bus()
    info = codec.encode(RunInfo(run_id=config.run_id, config=forged.to_msgpack()))
    world_bus.serve(keys.run_info(config.run_id), lambda: info)
    agent = AgentNode(bus, config.run_id, 0, on_stop=bus.close)
    agent.start()
    net.run(until=agent.stopped.is_set, max_virtual_s=10)
    assert agent.exit_code == 2 and "unusable RunInfo" in agent.reason and "nested more than 32 deep" in agent.reason
    world_bus.close()


def test_before_the_run_begins_an_agent_waits_out_its_join_timeout_for_the_worlds_token(
    make_config: Callable[..., RunConfig],
) -> None:
    """The world's token goes before the first feedback (the agent's session reopening on a loaded machine):
    the agent waits for it as long as it waits to join, not END_GRACE_S, and stops only if it stays gone."""
    from pvfh_swarm.agent.node import END_GRACE_S

    config = make_config("sim2", robots=1, max_steps=5)
    net = InMemoryNetwork(virtual_time=True)
    world_bus, bus = net.bus(), net.bus()
    info = codec.encode(RunInfo(run_id=config.run_id, config=config.to_msgpack()))
    world_bus.serve(keys.run_info(config.run_id), lambda: info)
    token = world_bus.declare_token(keys.alive_world(config.run_id))
    agent = AgentNode(bus, config.run_id, 0, join_timeout_s=30.0, on_stop=bus.close)
    agent.start()
    net.run(until=lambda: agent.info is not None, max_virtual_s=5)
    net.run(until=agent.stopped.is_set, max_virtual_s=1)  # it sees the token
    token.close()
    net.run(until=agent.stopped.is_set, max_virtual_s=END_GRACE_S * 5)
    assert not agent.stopped.is_set(), agent.reason
    token = world_bus.declare_token(keys.alive_world(config.run_id))  # back: it goes on waiting for the start
    net.run(until=agent.stopped.is_set, max_virtual_s=40)
    assert not agent.stopped.is_set(), agent.reason
    token.close()
    t0 = net.now()
    net.run(until=agent.stopped.is_set, max_virtual_s=60)
    assert agent.stopped.is_set() and "the world disappeared" in agent.reason and agent.exit_code == 1
    assert 30.0 <= net.now() - t0 < 31.0
    world_bus.close()
