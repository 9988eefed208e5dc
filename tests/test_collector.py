"""The garbage collector around in-process runs: off for a join, on (with the join's objects frozen)
for the steps, and as it was once the last run is over, however runs overlap."""

from __future__ import annotations

import gc
import threading
from collections.abc import Iterator

import pytest

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator import collector
from pvfh_swarm.orchestrator.inproc import run_inproc


@pytest.fixture(autouse=True)
def collector_restored() -> Iterator[None]:
    """Whatever a test does, the next one starts with the collector on and nothing frozen."""
    yield
    gc.unfreeze()
    gc.enable()


def test_a_run_holds_the_collector_off_for_its_join_only() -> None:
    seen: list[tuple[bool, int]] = []
    spec = RunConfig.from_scenario("sim2", run_id="gc", robots=3, max_steps=3)
    result = run_inproc(spec, on_tick=lambda tick: seen.append((gc.isenabled(), gc.get_freeze_count())))
    assert result.steps_run == 3
    # every tick comes after the join: the collector is on, the join's objects frozen
    assert seen and all(enabled and frozen > 0 for enabled, frozen in seen), seen
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_a_collector_the_caller_turned_off_stays_off() -> None:
    gc.disable()
    run_inproc(RunConfig.from_scenario("sim2", run_id="gc-off", robots=2, max_steps=2))
    assert not gc.isenabled() and gc.get_freeze_count() == 0


def test_overlapping_runs_in_any_order_leave_the_collector_on() -> None:
    """Run A joins, run B joins, A ends, B ends (and the other ways round): never left off."""
    for order in (("a", "b"), ("b", "a")):
        a, b = collector.held_for_the_join(), collector.held_for_the_join()
        joined_a, joined_b = a.__enter__(), b.__enter__()
        assert not gc.isenabled()  # both joining
        joined_a()
        assert not gc.isenabled()  # b still joining
        joined_b()
        assert gc.isenabled() and gc.get_freeze_count() > 0
        first, second = (a, b) if order == ("a", "b") else (b, a)
        first.__exit__(None, None, None)
        assert gc.isenabled() and gc.get_freeze_count() > 0  # the other run is still stepping
        second.__exit__(None, None, None)
        assert gc.isenabled() and gc.get_freeze_count() == 0, order


def test_a_run_that_ends_in_its_join_gives_the_collector_back() -> None:
    """A run stopped before its first step (an error, a signal) still turns the collector on again."""
    with pytest.raises(RuntimeError), collector.held_for_the_join():
        assert not gc.isenabled()
        raise RuntimeError("stopped in the join")
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_runs_in_threads_leave_the_collector_on() -> None:
    errors: list[BaseException] = []

    def one(k: int) -> None:
        try:
            run_inproc(RunConfig.from_scenario("sim2", run_id=f"gc-t{k}", robots=2, max_steps=5 + 3 * k))
        except BaseException as exc:  # reported by the test
            errors.append(exc)

    threads = [threading.Thread(target=one, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors and gc.isenabled() and gc.get_freeze_count() == 0
