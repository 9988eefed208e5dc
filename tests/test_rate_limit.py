"""Repeated drop lines are rate-limited: a burst an interval, then one line counting what was left out."""

from __future__ import annotations

import logging

import pytest

from pvfh_swarm.logs import RateLimitedLog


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
