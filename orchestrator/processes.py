"""Process supervision for a distributed run: the world and agent processes, their output, their end.

`Children` starts each child in a session of its own with its output going to
the run's `.log` file (through this process for the world, so its stdout
result line and its last error lines are kept; straight to the file for agents,
which tag their own lines), kills on purpose, waits, and leaves none behind.
`ProcessLauncher` is the fault injector's hands on real processes, and its
`ExitWatcher` says at once when an agent process ends without being told to
(the world then loses that robot without waiting out its grace).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import select
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import IO

_LOG = logging.getLogger("pvfh_swarm.orchestrator")

EXIT_GRACE_S = 10.0
"""How long children get to exit by themselves before SIGTERM, then SIGKILL."""
KEPT_LINES = 20
"""Last stderr lines kept per piped child (to say why it died)."""


class Children:
    """Child processes of one run; `close()` leaves none behind."""

    def __init__(self, log_file: IO[str]) -> None:
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.log_file = log_file
        self.outputs: dict[str, list[str]] = {}
        """Every stdout line of each piped child."""
        self.errors: dict[str, collections.deque[str]] = {}
        """The last stderr lines of each piped child."""
        self._threads: list[threading.Thread] = []
        self._pumps: dict[str, list[threading.Thread]] = {}
        self._lock = threading.Lock()

    def start(
        self, name: str, argv: Sequence[str], pipe: bool = True, stdin: str | None = None
    ) -> subprocess.Popen[str]:
        """Start `argv` as child `name`; its output lines go to the run's log file.

        With `pipe`, its output passes through this process (stdout lines kept in
        `outputs`, the last stderr lines in `errors`, each written prefixed with
        `name`); without, the child writes to the log file itself, which spares two
        threads per child when there are hundreds of them. `stdin`, if given, is
        written to the child's standard input, which is then closed (the world's run record).
        """
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        out: int | IO[str] = subprocess.PIPE if pipe else self.log_file
        with self._lock:
            self.log_file.flush()
        feed = subprocess.DEVNULL if stdin is None else subprocess.PIPE
        proc = subprocess.Popen(
            list(argv), stdin=feed, stdout=out, stderr=out, text=True, env=env, start_new_session=True
        )
        self.procs[name] = proc
        if stdin is not None and proc.stdin is not None:
            with contextlib.suppress(BrokenPipeError):  # a child that died at once says why on stderr
                proc.stdin.write(stdin)
            with contextlib.suppress(BrokenPipeError):
                proc.stdin.close()
        if pipe:
            self.outputs[name] = []
            self.errors[name] = collections.deque(maxlen=KEPT_LINES)
            for stream, keep in ((proc.stdout, self.outputs[name].append), (proc.stderr, self.errors[name].append)):
                t = threading.Thread(target=self._pump, args=(name, stream, keep), daemon=True, name=f"pump-{name}")
                t.start()
                self._threads.append(t)
                self._pumps.setdefault(name, []).append(t)
        return proc

    def _pump(self, name: str, stream: IO[str] | None, keep: Callable[[str], None]) -> None:
        if stream is None:
            return
        for line in stream:
            keep(line.rstrip("\n"))
            with self._lock, contextlib.suppress(ValueError, OSError):
                self.log_file.write(f"{name}: {line}" if line.endswith("\n") else f"{name}: {line}\n")

    def drain(self, name: str, timeout_s: float = 2.0) -> None:
        """Wait until every line an exited piped child wrote has been read."""
        for t in self._pumps.get(name, ()):
            t.join(timeout_s)

    def kill(self, name: str, wait_s: float = 2.0) -> None:
        """SIGKILL child `name` and reap it (fault injection)."""
        proc = self.procs.get(name)
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(wait_s)

    def wait_all(self, names: Sequence[str], timeout_s: float) -> bool:
        """Wait up to `timeout_s` for the named children to exit; True if all did."""
        deadline = time.monotonic() + timeout_s
        for n in names:
            try:
                self.procs[n].wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                return False
        return True

    def close(self, grace_s: float = EXIT_GRACE_S) -> None:
        """SIGTERM every child still running, SIGKILL after `grace_s`; reap all."""
        for proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for proc in self.procs.values():
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                proc.wait()
        for t in self._threads:
            t.join(timeout=2.0)
        for proc in self.procs.values():
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()


class ProcessLauncher:
    """Starts and kills a run's agent and world processes (see `faults.Launcher`).

    Args:
        children: The run's children (the world is child "world").
        argv: The command line of robot `r`'s agent.
        on_exit: Called (on the watcher's thread) with a robot id and how its agent process
            ended, when the current process of that robot ends without `kill_agent`: a crash,
            or a kill from outside. None: nobody is told.
    """

    def __init__(
        self, children: Children, argv: Callable[[int], list[str]], on_exit: Callable[[int, str], None] | None = None
    ) -> None:
        self.children = children
        self.argv = argv
        self.current: dict[int, str] = {}
        self._generation: dict[int, int] = {}
        self.watcher = ExitWatcher(self._exited) if on_exit is not None else None
        self._on_exit = on_exit
        self._lock = threading.Lock()

    def start_agent(self, robot: int) -> None:
        """Start (or restart) robot `robot`'s process."""
        gen = self._generation.get(robot, -1) + 1
        self._generation[robot] = gen
        name = f"agent{robot}" if gen == 0 else f"agent{robot}.{gen}"
        with self._lock:
            self.current[robot] = name
        proc = self.children.start(name, self.argv(robot), pipe=False)
        if self.watcher is not None:
            self.watcher.watch(proc.pid, (robot, name))

    def exited(self) -> int:
        """How many agent processes started here have ended (those no longer count as starting)."""
        return sum(1 for name, p in self.children.procs.items() if name.startswith("agent") and p.poll() is not None)

    def kill_agent(self, robot: int) -> bool:
        """SIGKILL robot `robot`'s process and reap it (so a replacement never overlaps it)."""
        with self._lock:
            name = self.current.pop(robot, None)
        if name is None:
            return False  # not one of ours (an agent on a board)
        self.children.kill(name)
        return True

    def kill_world(self) -> None:
        """SIGKILL the world process."""
        self.children.kill("world")

    def close(self) -> None:
        """Stop watching (the run is over: its agents' exits are news to nobody)."""
        if self.watcher is not None:
            self.watcher.close()

    def _exited(self, who: tuple[int, str]) -> None:
        robot, name = who
        with self._lock:
            if self.current.get(robot) != name:
                return  # killed on purpose, or replaced: not news
            del self.current[robot]
        proc = self.children.procs[name]
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(1.0)  # its pidfd is readable: it has ended, this reaps it
        code = proc.returncode
        how = f"killed by {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
        assert self._on_exit is not None
        self._on_exit(robot, how)


class ExitWatcher:
    """One thread that learns of a process's end the moment it happens (a pidfd each, one epoll).

    Linux's `pidfd_open` makes a process's end readable on a file descriptor, so
    a thousand agents cost one thread and no polling interval (epoll takes new
    descriptors while it waits). Without them (another OS) nothing is watched, and
    the world finds a dead agent by its token alone.
    """

    def __init__(self, on_exit: Callable[[tuple[int, str]], None]) -> None:
        self._on_exit = on_exit
        self._epoll = select.epoll() if hasattr(select, "epoll") and hasattr(os, "pidfd_open") else None
        self._fds: dict[int, tuple[int, str]] = {}
        self._wake_r, self._wake_w = os.pipe()
        if self._epoll is not None:
            self._epoll.register(self._wake_r, select.EPOLLIN)
        self._lock = threading.Lock()
        self._closed = False
        self._thread: threading.Thread | None = None

    def watch(self, pid: int, who: tuple[int, str]) -> None:
        """Call `on_exit(who)` once process `pid` (a child of ours) has ended."""
        if self._epoll is None:
            return
        try:
            fd = os.pidfd_open(pid)
        except OSError:  # gone already, or pidfds not permitted here
            return
        with self._lock:
            if self._closed:
                os.close(fd)
                return
            self._fds[fd] = who
            self._epoll.register(fd, select.EPOLLIN)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, daemon=True, name="exit-watcher")
                self._thread.start()

    def _run(self) -> None:
        assert self._epoll is not None
        while True:
            try:
                ready = [fd for fd, _ in self._epoll.poll()]
            except (OSError, ValueError):  # closed under it: a join that timed out
                return
            if self._wake_r in ready:
                return
            for fd in ready:
                with self._lock:
                    who = self._fds.pop(fd, None)
                    if who is not None:
                        self._epoll.unregister(fd)
                        os.close(fd)
                if who is not None:
                    try:
                        self._on_exit(who)
                    except Exception:  # a report that fails must not stop the watching
                        _LOG.exception("reporting the end of %s failed", who[1])

    def close(self) -> None:
        """Stop the thread and close every descriptor."""
        with self._lock:
            self._closed = True
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(5.0)
        with self._lock:
            for fd in self._fds:
                os.close(fd)
            self._fds.clear()
            if self._epoll is not None:
                self._epoll.close()
        os.close(self._wake_r)
        os.close(self._wake_w)


@contextmanager
def _interrupts_to(handler: Callable[[int, object], None]) -> Iterator[None]:
    """While inside (main thread only), SIGINT and SIGTERM go to `handler`; their handlers are restored after.

    Swapped one at a time inside the `try` (a handler that raises between two swaps finds the first
    restored) and restored with both blocked (no handler runs between the restores).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    both = {signal.SIGINT, signal.SIGTERM}
    old: dict[int, object] = {}
    try:
        for sig in both:
            old[sig] = signal.signal(sig, handler)
        yield
    finally:
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, both)
        try:
            for signum, h in old.items():
                signal.signal(signum, h if h is not None else signal.SIG_DFL)  # type: ignore[arg-type]
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)


@contextmanager
def stop_on_signals(stop: list[str]) -> Iterator[None]:
    """While inside, SIGINT and SIGTERM append their name to `stop` instead of raising (main thread only)."""

    def handler(signum: int, frame: object) -> None:
        del frame
        stop.append(signal.Signals(signum).name)

    with _interrupts_to(handler):
        yield


@contextmanager
def signals_held() -> Iterator[None]:
    """While inside (main thread only), SIGINT and SIGTERM wait: each is raised again once out, for its handler.

    For a few statements that must not be cut in the middle by a handler that raises (a job handed to a
    worker and marked as its, half done, would leave a worker that holds no job taken for a busy one).
    """
    got: list[int] = []

    def hold(signum: int, frame: object) -> None:
        del frame
        got.append(signum)

    try:
        with _interrupts_to(hold):
            yield
    finally:
        for held in dict.fromkeys(got):
            signal.raise_signal(held)


@contextmanager
def born_ignoring_signals() -> Iterator[None]:
    """While inside (main thread), a process started ignores SIGINT and SIGTERM from birth; this one loses none.

    For a sweep's pool worker (`experiments.executors`): it ignores both once it serves jobs;
    before that it is importing the package, and a Ctrl-C to the sweep's process group then
    printed a `KeyboardInterrupt` traceback from it. An ignored disposition is inherited
    through the spawn's exec (a handler is not); the signals are blocked meanwhile, so one
    that comes is delivered here once out.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    both = {signal.SIGINT, signal.SIGTERM}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, both)
    try:
        old = {signum: signal.signal(signum, signal.SIG_IGN) for signum in both}
        try:
            yield
        finally:
            for signum, handler in old.items():
                signal.signal(signum, handler if handler is not None else signal.SIG_DFL)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
