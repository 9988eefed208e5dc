"""A robot's (or the recorder's) token reported gone before the start while it is alive (a route's
change in a router mesh whose re-put never came): the world asks the bus again
(`world/membership.rewatch`), in virtual time.

The world and robots are tests/test_world_node_rules.py's; the spurious leave is delivered to the
node's watcher callback as Zenoh delivers one (a DELETE sample for a token that is still declared).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import pytest
from test_world_grace import GRACE_S, Flaky
from test_world_grace import world as grace_world
from test_world_node import RUN, SCENARIO, FakeRobot
from test_world_node_rules import world

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.transports.memory import InMemoryNetwork
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port, zenoh_config
from pvfh_swarm.world.membership import REWATCH_S
from pvfh_swarm.world.node import WorldNode


def spurious_leave(net: InMemoryNetwork, at_s: float, robot: int, node_leave: Callable[[str], None]) -> None:
    """At `at_s`, tell the node that `robot`'s token went, though the robot's token is still declared."""
    key = keys.alive_robot(RUN, robot)
    net.bus().call_later(at_s, lambda: node_leave(key))


def watchers(net: InMemoryNetwork) -> int:
    return len(net._watchers.entries)


def test_a_token_reported_gone_but_alive_is_found_again_and_the_run_starts_when_the_last_robot_joins(
    caplog: pytest.LogCaptureFixture,
) -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, starts_at={1: 5.0})
    spurious_leave(net, 2.0, 0, w.node._on_leave)
    before = watchers(net)
    with caplog.at_level(logging.INFO, logger="pvfh_swarm.world"):
        w.run()
    assert w.node.result is not None and w.node.result.failed is None, w.node.result
    assert w.tick_time(0) == 5.0  # not the join timeout: robot 0 was found again at 3.0 s
    assert "robot 0's token went before the start" in caplog.text
    assert [e.robot for e in w.named("robot_joined")] == [0, 0, 1]  # joined, found again (at 3.0 s), joined
    assert watchers(net) == before  # the old watcher went with the new one's coming


def test_the_run_starts_one_rewatch_after_the_leave_when_everyone_else_is_there() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, observer_at=4.5)  # the observer holds the start
    spurious_leave(net, 4.0, 0, w.node._on_leave)
    w.run()
    assert w.tick_time(0) == 4.0 + REWATCH_S


def test_an_observers_token_reported_gone_but_alive_before_the_start_is_found_again(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The recorder's token goes at 4.5 s while it is alive; robot 1 comes at 5.0: the run starts when
    the ask finds the recorder, one REWATCH_S after the leave, not at the join timeout."""
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, starts_at={1: 5.0}, join_timeout_s=60.0)
    recorder = keys.alive_recorder(RUN)
    net.bus().call_later(4.5, lambda: w.node._on_leave(recorder))
    before, first, kept = watchers(net), w.node._observer_watch[recorder], []
    net.bus().call_later(6.0, lambda: kept.append(w.node._observer_watch[recorder]))
    with caplog.at_level(logging.INFO, logger="pvfh_swarm.world"):
        w.run()
    assert w.node.result is not None and w.node.result.failed is None, w.node.result
    assert w.tick_time(0) == 4.5 + REWATCH_S
    assert f"observer {recorder}'s token went before the start" in caplog.text
    assert watchers(net) == before
    assert kept and kept[0] is not first  # the new watcher, which found it


def test_the_new_watcher_is_kept_when_its_own_join_started_the_run_before_it_was_swapped_in() -> None:
    """The new watcher's first report can reach the node before `rewatch` takes the lock again (Zenoh
    delivers on its own threads); if it starts the run, the new watcher is still the one kept: the old
    one told of a leave of a token that was alive, and may never tell of its real leave."""
    net = InMemoryNetwork(virtual_time=True)
    w = world([FakeRobot(net, 0), FakeRobot(net, 1)], net, starts_at={1: 5.0}, join_timeout_s=60.0)
    recorder, node = keys.alive_recorder(RUN), w.node
    watch = node.bus.watch_tokens

    def watch_and_report_at_once(key: str, on_join: Callable[[str], None], on_leave: Callable[[str], None]) -> object:
        handle = watch(key, on_join, on_leave)
        if key == recorder:
            on_join(key)  # before rewatch swaps it in
        return handle

    node.bus.watch_tokens = watch_and_report_at_once  # type: ignore[method-assign]
    net.bus().call_later(4.5, lambda: node._on_leave(recorder))  # robot 1 comes at 5.0; asked again at 5.5
    first, kept = node._observer_watch[recorder], []
    net.bus().call_later(6.0, lambda: kept.append(node._observer_watch[recorder]))
    w.run()
    assert w.node.result is not None and w.node.result.failed is None, w.node.result
    assert w.tick_time(0) == 4.5 + REWATCH_S
    assert kept and kept[0] is not first


def test_an_observer_that_really_left_before_the_start_is_asked_for_until_the_join_timeout_names_it(
    caplog: pytest.LogCaptureFixture,
) -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = world(
        [FakeRobot(net, 0), FakeRobot(net, 1)], net, starts_at={1: 3.0}, observer_leaves_at=2.0, join_timeout_s=10.0
    )
    before = watchers(net)
    with caplog.at_level(logging.DEBUG, logger="pvfh_swarm.world"):
        w.run()
    result, recorder = w.node.result, keys.alive_recorder(RUN)
    assert result is not None and result.failed == f"join timeout: observers [{recorder!r}] did not join within 10.0 s"
    asked = sum(r.getMessage() == f"asking the bus again for observer {recorder}'s token" for r in caplog.records)
    assert asked == 7  # at 3, 4, ..., 9 s
    assert watchers(net) == before


def asks(caplog: pytest.LogCaptureFixture) -> int:
    return sum(r.getMessage() == "asking the bus again for the robots' tokens" for r in caplog.records)


def test_a_robot_that_really_left_is_asked_for_every_second_until_the_join_timeout_which_names_it(
    caplog: pytest.LogCaptureFixture,
) -> None:
    net = InMemoryNetwork(virtual_time=True)
    gone = FakeRobot(net, 0)
    w = world([gone, FakeRobot(net, 1)], net, starts_at={1: 5.0}, join_timeout_s=10.0)
    before = watchers(net)

    def leave() -> None:
        assert gone.bus is not None
        gone.bus.close()

    net.bus().call_later(2.0, leave)
    with caplog.at_level(logging.DEBUG, logger="pvfh_swarm.world"):
        w.run()
    result = w.node.result
    assert result is not None and result.failed == "join timeout: robots [0] did not join within 10.0 s"
    assert asks(caplog) == 7  # at 3, 4, ..., 9 s; at 10 s the join timeout (set first) came first
    assert watchers(net) == before  # one watcher at a time, however many times it asked


def test_an_ask_overtaken_by_an_earlier_one_does_not_start_a_second_series(caplog: pytest.LogCaptureFixture) -> None:
    """Grace 1 s: robot 0's token goes at 0.25 (asked at 0.75, next at 1.75), robot 1's at 0.95 (asked
    at 1.45, which overtakes 1.75; next at 2.45); both are lost by their grace (1.25, 1.95), so at 2.45
    nobody is away. Two asks: the one due at 1.75 was dropped, not a series of its own."""
    net = InMemoryNetwork(virtual_time=True)
    robots = [Flaky(net, 0, leave_s=0.25), Flaky(net, 1, leave_s=0.95)]
    w = grace_world(list(robots), net, GRACE_S)
    with caplog.at_level(logging.DEBUG, logger="pvfh_swarm.world"):
        w.run()
    assert "robot 0 lost at step 3 (liveliness)" in caplog.text and "robot 1 lost at step 4" in caplog.text
    assert asks(caplog) == 2


def test_in_the_run_a_token_reported_gone_but_alive_is_found_within_the_grace_and_the_robot_not_lost() -> None:
    net = InMemoryNetwork(virtual_time=True)
    w = grace_world([FakeRobot(net, 0), FakeRobot(net, 1)], net, GRACE_S)  # paced: a step every 0.1 s
    spurious_leave(net, 0.25, 1, w.node._on_leave)  # it answers on, its token declared all along
    w.run()
    result = w.node.result
    assert result is not None and result.failed is None and result.robots_lost == (), result
    (back,) = [e for e in w.named("robot_joined") if e.detail == "reconnected"]
    assert back.robot == 1 and back.value == pytest.approx(1000.0 * min(REWATCH_S, GRACE_S / 2))


@pytest.mark.parametrize("who", ["robot", "recorder"])
def test_on_zenoh_the_new_watcher_finds_a_token_reported_gone_but_alive(who: str) -> None:
    """The same on real Zenoh sessions: the world's router and a robot's (or the recorder's) client
    session on loopback."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    config = RunConfig.from_text(SCENARIO.format(max_steps=3), "open.toml", run_id=RUN, policy="none", seed=7)
    recorder = keys.alive_recorder(RUN)
    key = keys.alive_robot(RUN, 0) if who == "robot" else recorder
    with ZenohBus(zenoh_config("router", listen=[endpoint])) as world_bus:
        node = WorldNode(world_bus, config, wait_for=[recorder] if who == "recorder" else [])

        def there() -> bool:
            return node._joined == {0} if who == "robot" else node._present == {recorder}

        node.open()
        try:
            with ZenohBus(zenoh_config("client", connect=[endpoint])) as session:
                session.declare_token(key)
                assert until(there), f"the {who}'s token never reached the world"
                node._on_leave(key)  # as a DELETE sample of a route's change would
                assert not there()
                assert until(there), f"the {who} was not found again"
        finally:
            node.close()


def until(condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True
