"""An attacker on a run's bus, connected before the run can start (tests/test_hostile.py, tests/test_fuzz.py).

`run_attacked` starts the run with `boards=1`: its last robot is started by the
attacker, as a board would be, once the attacker is on the bus and the world is
up. So the run cannot start, nor end, before the attack lands, however late a
loaded machine connects the attacker (a 60-step run is over in a second).
"""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.runner import Zenoh, run
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import decode
from pvfh_swarm.protocol.messages import RunResult, Tick
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, zenoh_config

Act = Callable[[ZenohBus, Tick], bool]
"""`act(bus, tick)`, called for each tick until it returns True (the attack went out)."""


def run_attacked(config: RunConfig, act: Act, log: Path, endpoint: str) -> tuple[RunResult, Path]:
    """Run `config` over Zenoh, its world listening on `endpoint`, with `act` on the bus as its attacker.

    Returns:
        The run's result, and the file holding the stderr of its last robot (the attacker's board).

    Raises:
        AssertionError: the attack never went out whole (`act` never returned True).
    """
    board = log.with_name(f"{log.stem}.board.log")
    attack = _Attack(config.run_id, act, config.robots - 1, endpoint, board)
    try:
        result = run(config, Zenoh(listen=endpoint, boards=1), log)
    finally:
        attack.end()
    assert attack.done.is_set(), "the attack never went out"
    return result, board


class _Attack:
    """A client on the bus calling `act` for each tick; it starts robot `robot` once it and the world are up."""

    def __init__(self, run_id: str, act: Act, robot: int, endpoint: str, board: Path) -> None:
        self.done = threading.Event()
        self.boards: list[subprocess.Popen[bytes]] = []
        argv = [sys.executable, "-m", "pvfh_swarm.agent.cli", "--id", str(robot), "--connect", endpoint]
        argv += ["--run-id", run_id]

        def main() -> None:
            with ZenohBus(zenoh_config("client", connect=[endpoint], connect_timeout_ms=30_000)) as bus:

                def on_tick(_key: str, payload: bytes) -> None:
                    if not self.done.is_set() and act(bus, decode(payload)):  # type: ignore[arg-type]
                        self.done.set()

                bus.subscribe(keys.tick(run_id), on_tick)
                world_up = threading.Event()  # declared after the subscription, on the same link: in place
                bus.watch_tokens(keys.alive_world(run_id), lambda _k: world_up.set(), lambda _k: None)
                if not world_up.wait(60):
                    return
                with board.open("w") as err:
                    self.boards.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err))
                self.done.wait(120)

        self.thread = threading.Thread(target=main, daemon=True)
        self.thread.start()

    def end(self) -> None:
        """Wait for the attacker, then for its board (which ends with the run), killing what lingers."""
        self.thread.join(30)
        for p in self.boards:
            try:
                p.wait(30)
            finally:
                if p.poll() is None:
                    p.kill()
                    p.wait()
