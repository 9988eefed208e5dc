"""An attacker on a run's bus, connected before the run can start (tests/test_hostile.py, tests/test_fuzz.py).

The attacked run is started with `boards=1`: its last robot is started by the
attacker, as a board would be, once the attacker is on the bus and the world is
up. So the run cannot start, nor end, before the attack lands, however late a
loaded machine connects the attacker (a 60-step run is over in a second).
"""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import decode
from pvfh_swarm.protocol.messages import Tick
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, zenoh_config


def attacker(endpoint: str, run: str, act: Callable[[ZenohBus, Tick], bool], robot: int, board: Path) -> Attack:
    """A client on the bus that calls `act(bus, tick)` for each tick until it returns True.

    It also starts robot `robot`, the run's last, as a board would be (the run is started
    with `boards=1`), once it is itself on the bus and the world is up: the run cannot start,
    nor end, before the attack can land, however late a loaded machine connects it.
    The board's stderr goes to `board`.
    """
    attack = Attack(threading.Thread(daemon=True), threading.Event(), [])

    def main() -> None:
        with ZenohBus(zenoh_config("client", connect=[endpoint], connect_timeout_ms=30_000)) as bus:

            def on_tick(_key: str, payload: bytes) -> None:
                if not attack.done.is_set() and act(bus, decode(payload)):  # type: ignore[arg-type]
                    attack.done.set()

            bus.subscribe(keys.tick(run), on_tick)
            world_up = threading.Event()  # declared after the subscription, on the same link: in place
            bus.watch_tokens(keys.alive_world(run), lambda _k: world_up.set(), lambda _k: None)
            if not world_up.wait(60):
                return
            argv = [sys.executable, "-m", "pvfh_swarm.agent.cli", "--id", str(robot), "--connect", endpoint]
            argv += ["--run-id", run]
            with board.open("w") as err:
                attack.boards.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err))
            attack.done.wait(120)

    attack.thread = threading.Thread(target=main, daemon=True)
    attack.thread.start()
    return attack


@dataclass
class Attack:
    thread: threading.Thread
    done: threading.Event
    boards: list[subprocess.Popen[bytes]]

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
