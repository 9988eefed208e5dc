"""A signal that lands while the local pool hands a job to a worker: the sweep still stops its runs at once.

In a soak round, SIGTERM to `pvfh-experiment sweep --jobs 2` under load took 30.3 s to stop the
sweep: the interrupt wait (`INTERRUPT_WAIT_S`) ran out and a worker was killed. A handler that
raises between "this worker holds job J" and J's message being sent leaves a worker waiting for
a job it never gets, deaf to the SIGINT that stops a run, taken for a busy one. Here the signal
is sent by the pool's own process from inside that window (the send of the second job), for
real: `os.kill` of its own pid.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

import pytest

from pvfh_swarm.experiments import executors
from pvfh_swarm.experiments.executors import LocalExecutor, RunOptions, SweepInterrupted
from pvfh_swarm.experiments.jobs import Job, log_complete
from pvfh_swarm.experiments.resume import run_jobs
from pvfh_swarm.orchestrator.processes import born_ignoring_signals

pytestmark = pytest.mark.timeout(120)  # not no_leftover_processes: spawn's resource tracker stays with pytest


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["sigterm", "sigint"])
def test_a_signal_while_a_job_is_handed_over_stops_the_worker_without_killing_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, sig: signal.Signals
) -> None:
    jobs = [Job("t", "sim2", "stress", s, (), 300) for s in (1, 2, 3)]
    monkeypatch.setattr(executors, "INTERRUPT_WAIT_S", 20.0)  # a worker that answers does so in a second or two
    sent: list[object] = []
    send = Connection.send

    def send_then_signal(self: Connection, obj: Any) -> None:
        if isinstance(obj, tuple):  # a job (None stops a worker)
            sent.append(obj)
            if len(sent) == 2:
                os.kill(os.getpid(), sig)  # its handler runs before the next statement, unless held
        send(self, obj)

    monkeypatch.setattr(Connection, "send", send_then_signal)
    kills: list[int | None] = []
    kill = BaseProcess.kill

    def counted_kill(self: BaseProcess) -> None:
        kills.append(self.pid)
        kill(self)

    monkeypatch.setattr(BaseProcess, "kill", counted_kill)
    logs = tmp_path / "logs"
    with (
        caplog.at_level(logging.WARNING, logger="pvfh_swarm.experiments"),
        pytest.raises((SweepInterrupted, KeyboardInterrupt)),
    ):
        run_jobs(jobs, logs, LocalExecutor(1), RunOptions())
    assert kills == [] and "did not stop its run" not in caplog.text  # it had its job, and stopped it when told
    assert len(sent) == 2
    assert log_complete(jobs[0].log(logs)) and not jobs[2].log(logs).exists()  # the second: whole, or none
    assert [p.name for p in logs.iterdir() if p.name.startswith(".")] == []  # no partial file
    assert multiprocessing.active_children() == []  # the worker stopped and reaped


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["sigint", "sigterm"])
def test_a_worker_signalled_while_it_starts_lives_on_and_stops_when_asked(sig: signal.Signals) -> None:
    """Ctrl-C to the sweep's process group while a new worker still imports: it ignores it from birth.

    Before, the worker took the signal before its `_serve` ignored it: a `KeyboardInterrupt`
    traceback from its imports on the sweep's stderr (or, earlier still, killed by it).
    """
    worker = executors._Worker(multiprocessing.get_context("spawn"))
    try:
        os.kill(worker.proc.pid, sig)  # at once: the interpreter has not got to `_serve` yet
        worker.proc.join(3.0)  # long enough to import and die of it, were it not ignored
        assert worker.proc.is_alive(), f"the starting worker died of {sig.name}: exit code {worker.proc.exitcode}"
    finally:
        worker.close()
    assert worker.proc.exitcode == 0
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        with born_ignoring_signals():
            os.kill(os.getpid(), signal.SIGINT)  # the sweep's own Ctrl-C, meanwhile: kept, not lost
            assert not held
        assert held == [signal.SIGINT]
    finally:
        signal.signal(signal.SIGINT, previous)
