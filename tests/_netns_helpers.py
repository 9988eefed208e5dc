"""Network namespaces as stand-in hosts (a base station and boards) for tests/test_netns.py.

Also a script: `python tests/_netns_helpers.py observe --connect EP --run-id R`
connects to the world as a plain Zenoh client and prints one line per tick
(`step N`), per world event (`event NAME ROBOT`) and per liveliness token of the
run (`token join KEY`, `token leave KEY`), flushed, until killed.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import secrets
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

NET = "10.77"
"""Addresses inside the test's own namespaces: board i's link is 10.77.i.0/24 (base .1, board .2)."""


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run `ip ARGS...`; raise with its stderr if `check` and it fails."""
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr.strip()}")
    return proc


def netns_unavailable() -> str | None:
    """None if this process may create network namespaces, else the precise reason it may not."""
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    probe = f"pvfhprobe{os.getpid()}{secrets.token_hex(3)}"
    proc = ip("netns", "add", probe, check=False)
    if proc.returncode != 0:
        return f"`ip netns add {probe}` is not permitted here: {proc.stderr.strip()}"
    ip("netns", "del", probe, check=False)
    return None


@dataclass
class Board:
    """One board namespace and its veth link to the base station."""

    index: int
    netns: str
    base_ifname: str
    board_ifname: str

    @property
    def base_address(self) -> str:
        """The base station's address on this board's link."""
        return f"{NET}.{self.index}.1"

    @property
    def address(self) -> str:
        """The board's address."""
        return f"{NET}.{self.index}.2"

    def cut(self) -> None:
        """Pull the cable: the board's end of the link goes down (no FIN, no RST; only leases notice)."""
        ip("-n", self.netns, "link", "set", self.board_ifname, "down")


@dataclass
class Topology:
    """A base-station namespace and `boards` board namespaces, one veth pair each.

    Names are unique per instance; `close()` removes every namespace and link it
    made (deleting a namespace deletes the veth ends inside it) and is safe to
    call after a partial `open()`.
    """

    boards_wanted: int
    tag: str = field(default_factory=lambda: f"{os.getpid() % 10000}{secrets.token_hex(2)}")
    base: str = ""
    boards: list[Board] = field(default_factory=list)
    _made: list[str] = field(default_factory=list)

    def open(self) -> Topology:
        """Create the namespaces and links (raises RuntimeError with ip's message on failure)."""
        self.base = f"pvfh-{self.tag}-base"
        self._add_ns(self.base)
        for i in range(1, self.boards_wanted + 1):
            board = Board(i, f"pvfh-{self.tag}-b{i}", f"vb{self.tag}{i}", f"vr{self.tag}{i}")
            self._add_ns(board.netns)
            self.boards.append(board)
            ip("link", "add", board.base_ifname, "netns", self.base, "type", "veth", "peer", "name",
               board.board_ifname, "netns", board.netns)  # fmt: skip
            ip("-n", self.base, "addr", "add", f"{board.base_address}/24", "dev", board.base_ifname)
            ip("-n", board.netns, "addr", "add", f"{board.address}/24", "dev", board.board_ifname)
            ip("-n", self.base, "link", "set", board.base_ifname, "up")
            ip("-n", board.netns, "link", "set", board.board_ifname, "up")
        for board in self.boards:
            _wait_reachable(self.base, board.address)
        return self

    def _add_ns(self, name: str) -> None:
        ip("netns", "add", name)
        self._made.append(name)
        ip("-n", name, "link", "set", "lo", "up")

    def close(self) -> None:
        """Delete everything this topology made (namespaces, and any veth left in the root namespace)."""
        for board in self.boards:
            ip("link", "del", board.base_ifname, check=False)  # only if creation stopped half-way
        for name in reversed(self._made):
            ip("netns", "del", name, check=False)
        self._made.clear()

    def leftovers(self) -> list[str]:
        """Namespaces of this topology that still exist (for the test's own check)."""
        listed = ip("netns", "list", check=False).stdout
        return [line.split()[0] for line in listed.splitlines() if line.startswith(f"pvfh-{self.tag}-")]


BRIDGE_NET = "10.78.0"
"""Addresses of `Bridged` sites: site i is 10.78.0.(i + 1)/24 on the one bridge."""


@dataclass
class Site:
    """One site namespace on the bridge: its address and the veth end it holds."""

    index: int
    netns: str
    ifname: str
    hub_ifname: str

    @property
    def address(self) -> str:
        return f"{BRIDGE_NET}.{self.index + 1}"

    def cut(self) -> None:
        """Pull the site's cable: its end of the link goes down (no FIN, no RST; only leases notice)."""
        ip("-n", self.netns, "link", "set", self.ifname, "down")


@dataclass
class Bridged:
    """`sites_wanted` site namespaces on one bridge, which lives in a hub namespace of its own.

    Site 0 is the base station. Every name is unique per instance; `close()`
    deletes every namespace made (with them the bridge and the veth pairs) and
    is safe after a partial `open()`.
    """

    sites_wanted: int
    tag: str = field(default_factory=lambda: f"{os.getpid() % 10000}{secrets.token_hex(2)}")
    hub: str = ""
    sites: list[Site] = field(default_factory=list)
    _made: list[str] = field(default_factory=list)

    def open(self) -> Bridged:
        """Create the hub with its bridge, the sites and their links (RuntimeError with ip's message on failure)."""
        self.hub = f"pvfh-{self.tag}-hub"
        self._add_ns(self.hub)
        bridge = f"br{self.tag}"
        ip("-n", self.hub, "link", "add", bridge, "type", "bridge")
        ip("-n", self.hub, "link", "set", bridge, "up")
        for i in range(self.sites_wanted):
            site = Site(i, f"pvfh-{self.tag}-s{i}", f"vs{self.tag}{i}", f"vh{self.tag}{i}")
            self._add_ns(site.netns)
            self.sites.append(site)
            ip("-n", self.hub, "link", "add", site.hub_ifname, "type", "veth", "peer", "name", site.ifname,
               "netns", site.netns)  # fmt: skip
            ip("-n", self.hub, "link", "set", site.hub_ifname, "master", bridge)
            ip("-n", self.hub, "link", "set", site.hub_ifname, "up")
            ip("-n", site.netns, "addr", "add", f"{site.address}/24", "dev", site.ifname)
            ip("-n", site.netns, "link", "set", site.ifname, "up")
        for site in self.sites[1:]:
            _wait_reachable(self.sites[0].netns, site.address)
        return self

    def _add_ns(self, name: str) -> None:
        ip("netns", "add", name)
        self._made.append(name)
        ip("-n", name, "link", "set", "lo", "up")

    def close(self) -> None:
        """Delete every namespace this made (the bridge and veth pairs go with them)."""
        for name in reversed(self._made):
            ip("netns", "del", name, check=False)
        self._made.clear()

    def leftovers(self) -> list[str]:
        listed = ip("netns", "list", check=False).stdout
        return [line.split()[0] for line in listed.splitlines() if line.startswith(f"pvfh-{self.tag}-")]


def _wait_reachable(netns: str, address: str, timeout_s: float = 10.0) -> None:
    if shutil.which("ping") is None:
        return  # nothing to probe with; the links are up and Zenoh retries its connects
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if ip("netns", "exec", netns, "ping", "-c1", "-W1", address, check=False).returncode == 0:
            return
    raise RuntimeError(f"{address} unreachable from namespace {netns}")


def netns_argv(netns: str, argv: Sequence[str]) -> list[str]:
    """`argv` run inside namespace `netns` (`ip netns exec` execs it: the pid is the program's)."""
    return ["ip", "netns", "exec", netns, *argv]


class Lines:
    """A child's output stream read on a thread, with bounded waits for a matching line."""

    def __init__(self, stream: object) -> None:
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._pump, args=(stream,), daemon=True)
        self._thread.start()

    def _pump(self, stream: object) -> None:
        for line in stream:  # type: ignore[attr-defined]
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def wait(self, pred: object, timeout_s: float, start: int = 0) -> str | None:
        """The first line (in order, from line `start` on) for which `pred(line)` holds, waiting up to `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        seen = start
        with self._cond:
            while True:
                for line in self.lines[seen:]:
                    if pred(line):  # type: ignore[operator]
                        return line
                seen = len(self.lines)
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def text(self) -> str:
        """Everything read so far."""
        with self._cond:
            return "\n".join(self.lines)

    def join(self, timeout_s: float = 5.0) -> None:
        """Wait for the stream to end (after the child exited)."""
        self._thread.join(timeout_s)


def observe(connect: str, run: str) -> None:
    """Print `step N` per tick, `event NAME ROBOT` per world event (and `silent ROBOT MS ms DETAIL`
    after a `robot_lost`), `token join|leave KEY`, until killed."""
    from pvfh_swarm.protocol import keys
    from pvfh_swarm.protocol.codec import DecodeError, decode
    from pvfh_swarm.protocol.messages import Event, Tick
    from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, zenoh_config

    lock = threading.Lock()

    def say(line: str) -> None:  # one write per line: Zenoh calls back on several threads
        with lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    def on_sample(key: str, payload: bytes) -> None:
        try:
            msg = decode(payload)
        except DecodeError:
            return
        if isinstance(msg, Tick):
            say(f"step {msg.step}")
        elif isinstance(msg, Event):
            say(f"event {msg.name} {msg.robot}")
            if msg.name == "robot_lost":  # how long the world had not heard from it, by the world's clock
                say(f"silent {msg.robot} {msg.value:.0f} ms {msg.detail}")

    with ZenohBus(zenoh_config("client", connect=[connect], connect_timeout_ms=10_000)) as bus:
        bus.subscribe(keys.tick(run), on_sample)
        bus.subscribe(keys.world_event(run), on_sample)
        bus.watch_tokens(
            keys.alive_all(run),
            lambda key: say(f"token join {key}"),
            lambda key: say(f"token leave {key}"),
        )
        say("observing")
        with contextlib.suppress(KeyboardInterrupt):
            threading.Event().wait()


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="cmd", required=True)
    obs = sub.add_parser("observe")
    obs.add_argument("--connect", required=True)
    obs.add_argument("--run-id", required=True)
    args = parser.parse_args()
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    observe(args.connect, args.run_id)
