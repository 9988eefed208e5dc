"""The orchestrator's wait for the world's final messages on the bus after its printed result
(`orchestrator.distributed._wait_final`): it ends at a signal, and says so in the run's log when they
do not come."""

from __future__ import annotations

import io
import threading
import time
from typing import Any

import pytest

from pvfh_swarm.orchestrator import distributed
from pvfh_swarm.protocol.messages import Event


class Silent:
    """An observer to which the world's final messages never come (a `RunObserver`'s two waits)."""

    def __init__(self, final: Event | None = None) -> None:
        self.final = final

    def wait_final(self, result: Any, timeout_s: float) -> Event | None:
        time.sleep(timeout_s)
        return self.final

    def wait_answers(self, step: int, count: int, timeout_s: float) -> bool:
        time.sleep(timeout_s)
        return False


def test_a_signal_ends_the_wait_for_the_worlds_final_messages_at_once() -> None:
    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    log = io.StringIO()
    t0 = time.monotonic()
    distributed._wait_final(Silent(), None, log, stop.is_set)  # type: ignore[arg-type]
    assert time.monotonic() - t0 < 5.0  # not FINAL_WAIT_S (30 s)
    assert log.getvalue() == ""  # interrupted: the signal says why, not a missing event


@pytest.mark.parametrize(
    ("final", "what"),
    [
        (None, "result and finishing event"),
        (Event(step=3, name="run_finished", value=2), "answers to its final feedback"),
    ],
)
def test_final_messages_that_do_not_come_are_said_in_the_runs_log(
    monkeypatch: pytest.MonkeyPatch, final: Event | None, what: str
) -> None:
    monkeypatch.setattr(distributed, "FINAL_WAIT_S", 0.3)
    monkeypatch.setattr(distributed._sliced, "__defaults__", (0.3,))
    log = io.StringIO()
    distributed._wait_final(Silent(final), None, log, lambda: False)  # type: ignore[arg-type]
    assert log.getvalue() == (
        f"orchestrator: the world's {what} did not reach the recorder within 0.3 s:"
        " the log may lack the run's last messages\n"
    )
