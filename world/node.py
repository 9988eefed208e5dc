"""The world authority as a bus node: the engine's lockstep, driven by bus events and timers.

Lifecycle: joining (serving RunInfo, waiting for the expected robots' liveliness
tokens and any awaited observer) -> running (one lockstep step after another)
-> done (the result published). Each step: feedback goes to every live robot on
its `contact` key; once every live robot's command for the next step has
arrived, or the step deadline passes (a robot that misses it stays still for
that step, logged as `deadline_missed`), the engine resolves the step. The
deadline is a quiet time: `step_deadline_s` from the feedback, and from each
command that came in since, so that a swarm too big for its machine to answer
within one deadline is waited for while it answers, and a step with a robot
that never answers closes one deadline after the last answer.
Feedback not answered within `resend_after_s` is sent again (at least once), or
within `RESEND_SLACK` times the time half the swarm took to answer the last
step, if longer (at most half the deadline), counted anew from each answer as
the deadline is: a big swarm on a busy machine answers slowly, and repeating to
its tail while it still answers would only add load.
A robot whose token goes away is away for a grace (`grace_s`, the world
process's Zenoh lease): back within it, with no step closed without its
command meanwhile, it was never lost (a failover to another router; logged
`robot_joined`, detail `reconnected`); otherwise it is lost (`robot_lost`), and
with `respawn` one that comes back rejoins at its last pose. A robot is lost too
when it says so in place of its command (its policy made a move outside the
contract; what the pose keys may carry is `world/intake.py`'s). The world listens
to the robots' answers only (each a robot's pose and its command for the next step, one
message on its pose key; the world takes the command): a robot's own events are for
observers (the recorder logs them as they came).
Planned losses (`FaultPlan`) are applied at their step, and with `respawn`
the world waits at the next step for the replacement.
If an awaited observer (the recorder of the orchestrator that started the run)
leaves during the run, the run fails: no run goes on without anyone to record it
(before the start, its token is asked for again as a robot's is). With `record` the world
hands it the robots' pose and contact traffic in StepRecords (protocol/record.py), flushed
before each publication of its own: the router does not deliver those to it again.

Nothing here blocks or reads a clock of its own: every handler runs on a bus
thread (a Zenoh callback, a timer, or the one thread of a virtual-time
in-memory network) under the node's lock, and time is the bus's `now()`. So the
same node runs a distributed run in real time and an in-process run in virtual
time, where a two-second deadline takes no time at all.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from pvfh_swarm.config.faults import FAULT_DETAIL
from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.bus import Bus, BusClosedError, Handle
from pvfh_swarm.protocol.codec import encode
from pvfh_swarm.protocol.messages import Command, Event, RunInfo, Tick
from pvfh_swarm.protocol.record import RecordBuffer
from pvfh_swarm.world import membership
from pvfh_swarm.world.engine import StepOutcome, WorldEngine
from pvfh_swarm.world.intake import Intake
from pvfh_swarm.world.membership import Phase
from pvfh_swarm.world.result import RunResult, reason, result_of
from pvfh_swarm.world.timer import NodeTimer

_LOG = logging.getLogger("pvfh_swarm.world")

DEFAULT_RESEND_AFTER_S = 0.5
"""A robot that has not answered a step's feedback after this gets it again."""
RESEND_SLACK = 4.0
"""Feedback is repeated no sooner than this many times the time half the swarm took to answer the last step
(answers come in about evenly: the last is at about twice that; a few lossy robots do not move it)."""
DEFAULT_GRACE_S = 0.0
"""How long a robot whose token went may take to come back before it is lost (0: lost at once)."""
DEFAULT_JOIN_TIMEOUT_S = 60.0
"""How long the world waits for every expected robot to join (and for a respawned one to rejoin)."""


@dataclass
class _Pending:
    """The step being waited on: the commands in, and when to give up or resend."""

    step: int = 0
    commands: dict[int, Command] = field(default_factory=dict)
    deadline_s: float = 0.0
    """When the step closes without the robots that have not answered: a deadline after the last answer."""
    resend_s: float = 0.0
    every_s: float = 0.0
    """The step's repeat interval (`WorldNode._resend_delay`, fixed when its feedback goes out)."""
    half_s: float | None = None
    """When half the live robots had answered, from the feedback."""


class WorldNode:
    """Runs one run of a scenario as the authority on a bus.

    Args:
        bus: The bus (a Zenoh session in the world process, or in-memory).
        config: The run: its scenario, policy, seed, robots, cap, fault plan, step deadline
            (how long a step waits for every live robot's command) and pace (the least wall
            time between two steps' feedback, for someone watching it live).
        join_timeout_s: How long to wait for every expected robot (and a respawned one) to join.
        wait_for: Liveliness keys of observers to wait for before starting (the recorder);
            the run fails if one leaves while it runs.
        resend_after_s: Repeat a step's feedback to robots that have not answered after this.
        grace_s: A robot whose token goes is lost only if it is not back within this, or if a
            step closes without its command before then (docs/PROTOCOL.md, "Membership").
        scenario: `scenario_of(config)`, if the caller has it already.
        record: Hand the robots' traffic to the recorder in StepRecords (protocol/record.py).
    """

    def __init__(
        self,
        bus: Bus,
        config: RunConfig,
        join_timeout_s: float = DEFAULT_JOIN_TIMEOUT_S,
        wait_for: Iterable[str] = (),
        resend_after_s: float = DEFAULT_RESEND_AFTER_S,
        scenario: Scenario | None = None,
        grace_s: float = DEFAULT_GRACE_S,
        record: bool = False,
    ) -> None:
        self.bus = bus
        self.config = config
        self.info = RunInfo(run_id=config.run_id, config=config.to_msgpack())
        self.run = config.run_id
        robots = tuple(range(config.robots))
        self.engine = WorldEngine(scenario if scenario is not None else scenario_of(config), robots)
        self.expected = frozenset(robots)
        self.step_deadline_s = config.step_deadline_s
        self.join_timeout_s = join_timeout_s
        if not resend_after_s > 0.0:  # 0 would repeat at once, for ever (the step timer would spin)
            raise ValueError(f"resend_after_s must be > 0 s, got {resend_after_s!r}")
        self.resend_after_s = resend_after_s
        self.grace_s = grace_s
        self.faults = config.faults
        self.step_period_s = config.step_period_s
        self._halt_step = config.faults.world_kill_step()
        self._last_publish_s = -math.inf
        self._answer_s = 0.0
        """How long half the live robots took to answer the last step's feedback."""
        self.wait_for = frozenset(wait_for)
        self.phase = Phase.JOINING
        self.missed = 0
        self.resent = 0
        self.result: RunResult | None = None
        self.done = threading.Event()
        """Set once the result is published."""
        self.halted = threading.Event()
        """Set once the world has stopped at its planned death, without a result."""
        self._lock = threading.Lock()
        self._handles: list[Handle] = []
        self._token: Handle | None = None
        self._timer = NodeTimer(bus, self._lock)
        self._joined: set[int] = set()
        self._robot_watch: Handle | None = None
        self._observer_watch: dict[str, Handle] = {}
        self._rewatch_at = math.inf  # when tokens are next asked for again (membership.rewatch); inf: never
        self._present: set[str] = set()
        self._intake = Intake(bus, self.expected, self.engine.limit_m, self._event)
        self._last_seen_s = self._intake.last_seen_s
        self._away: dict[int, tuple[float, float]] = {}
        """Live robots whose token went, in grace: when it went, and ms it had been silent then."""
        self._pending = _Pending()
        self._sent: dict[int, bytes] = {}
        self._respawn: set[int] = set()
        self._respawn_deadline_s, self._decide_at_close = 0.0, False  # (the latter: see `_publish`)
        self._final = False
        self._contact_keys = {r: keys.contact(self.run, r) for r in robots}
        world_record = keys.world_record(self.run)
        self._record = RecordBuffer(lambda p: bus.publish(world_record, p)) if record else None

    # -- lifecycle ---------------------------------------------------------------

    def open(self) -> None:
        """Serve RunInfo, listen on the run's keys, declare the world's token; start once everyone is there."""
        run, bus = self.run, self.bus
        info = encode(self.info)
        self._handles += [
            bus.serve(keys.run_info(run), lambda: info),
            bus.subscribe(keys.all_poses(run), self._on_command),  # answers: a pose and the next command
            bus.subscribe(keys.orchestrator_event(run), self._on_orchestrator_event),
        ]
        self._robot_watch = bus.watch_tokens(keys.alive_robots(run), self._on_join, self._on_leave)
        for extra in sorted(self.wait_for):
            self._observer_watch[extra] = bus.watch_tokens(extra, self._on_join, self._on_leave)
        self._token = bus.declare_token(keys.alive_world(run))
        self._handles.append(self._token)
        with self._lock:
            self._timer.set(self.join_timeout_s, self._on_join_timeout)

    def stop(self, reason: str = "stopped") -> None:
        """Fail the run with `reason` as soon as a bus thread can (safe from a signal handler)."""
        with contextlib.suppress(BusClosedError):
            self.bus.call_later(0.0, lambda: self._locked(self._finish, reason))

    def close(self) -> None:
        """Undeclare everything this node declared (the bus stays open)."""
        with self._lock:
            self._timer.cancel()
            watch, self._robot_watch = self._robot_watch, None
            observers, self._observer_watch = list(self._observer_watch.values()), {}
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()
        for h in [*observers, *([watch] if watch is not None else [])]:
            h.close()

    def present(self) -> bool:
        """Whether any robot or awaited observer still holds its token (the process lingers for them)."""
        with self._lock:
            return bool(self._joined) or bool(self._present)

    def _locked(self, fn: Callable[..., None], *args: object) -> None:
        with self._lock:
            fn(*args)

    # -- timers (one at a time: world/timer.py) ---------------------------------

    def _on_join_timeout(self) -> None:
        if self.phase is Phase.JOINING:
            missing = sorted(self.expected - self._joined)
            extra = sorted(self.wait_for - self._present)
            what = f"robots {missing}" if missing else f"observers {extra}"
            self._finish(f"join timeout: {what} did not join within {self.join_timeout_s} s")

    def _on_step_timer(self) -> None:
        if self.phase is not Phase.RUNNING:
            return
        now = self.bus.now()
        if self._ready(now):
            self._advance()
            return
        p = self._pending
        if now >= p.resend_s:
            for r in self.engine.live:
                payload = self._sent.get(r)
                if r not in p.commands and payload is not None:
                    self.resent += 1
                    self._send(self._contact_keys[r], payload)
            p.resend_s = now + p.every_s
        # While a replacement is awaited the step closes no sooner than its wait ends: a step deadline
        # passed meanwhile would wake this timer again at once, and again (a busy loop till then).
        wake = min(p.resend_s, self._respawn_deadline_s if self._respawn else p.deadline_s)
        self._timer.set(max(0.0, wake - now), self._on_step_timer)

    # -- bus callbacks -----------------------------------------------------------

    @property
    def dropped(self) -> int:
        """Messages refused on the pose keys (the robots' answers) since the start."""
        return self._intake.dropped

    def _on_command(self, key: str, payload: bytes) -> None:
        with self._lock:
            if self._record is not None:
                self._record.add(key, payload)
            msg = self._intake.take(key, payload, self.engine.step)
            if msg is None or self.phase is not Phase.RUNNING:
                return  # refused; or before the start, or the answers to the final feedback after the end
            if isinstance(msg, Event):
                self._on_own_loss(msg)
                return
            pending = self._pending.step
            if msg.step == pending:
                if self.engine.is_live(msg.robot) and msg.robot not in self._pending.commands:
                    p = self._pending
                    p.commands[msg.robot] = msg
                    now = self.bus.now()  # the swarm still answers: wait, and repeat to nobody yet
                    p.deadline_s, p.resend_s = max(p.deadline_s, now + self.step_deadline_s), now + p.every_s
                    if p.half_s is None and 2 * len(p.commands) >= len(self.engine.live):
                        p.half_s = now - self._last_publish_s
                    if self._ready(now):
                        self._advance()
                return  # a repeat of a command already taken is not an error
            if msg.step == pending - 1:
                return  # a late repeat for the step just resolved
            why = "stale" if msg.step < pending else "from the future"
            what = f"command for step {msg.step} is {why} (waiting for step {pending})"
            self._intake.drop(key, what, self.engine.step)

    def _on_own_loss(self, ev: Event) -> None:
        """A robot says it is lost (its policy's move broke the contract): lose it at this step, once (lock held)."""
        if not self.engine.is_live(ev.robot):
            return  # lost already (a repeat), or lost by its token first
        _LOG.warning("robot %d lost at step %d: %s", ev.robot, self.engine.step, ev.detail)
        self._lose(ev.robot, 0.0, f"bad move: {ev.detail}"[:500])  # never FAULT_DETAIL: that kills the process
        if self._ready(self.bus.now()):
            self._advance()

    _on_join = membership.on_join
    _on_leave = membership.on_leave
    _on_orchestrator_event = membership.on_orchestrator_event
    _lose = membership.lose
    _grace_over = membership.grace_over
    _reconnected = membership.reconnected
    _rejoin = membership.rejoin
    _rewatch = membership.rewatch

    def _start_if_ready(self) -> None:
        if self.phase is Phase.JOINING and self._joined >= self.expected and self._present >= self.wait_for:
            self._start()

    # -- the step loop (lock held) -----------------------------------------------

    def _start(self) -> None:
        _LOG.info("run started with robots %s", sorted(self.engine.live))
        self.phase = Phase.RUNNING
        self._event(Event(step=0, name="run_started", detail=self.config.policy))
        self._pending = _Pending(step=1)
        self._publish(self.engine.start())

    def _ready(self, now: float) -> bool:
        """Whether the pending step can be resolved: every live robot answered or the deadline passed."""
        if self._respawn:
            if now < self._respawn_deadline_s:
                return False
            for robot in sorted(self._respawn):
                _LOG.info("robot %d was not respawned within %s s", robot, self.join_timeout_s)
            self._respawn.clear()
        p, live = self._pending, self.engine.live
        # commands only ever hold live robots' (see _on_command); a loss may leave one of a lost robot's
        return now >= p.deadline_s or (len(p.commands) >= len(live) and all(r in p.commands for r in live))

    def _advance(self) -> None:
        """Close the pending step: resolve it and publish, or finish the run."""
        engine, commands = self.engine, self._pending.commands
        self._intake.new_step()
        if self._decide_at_close:
            self._decide_at_close, self._final = False, engine.done
        if self._final:
            self._finish(None)  # the answers to the final feedback are in (or timed out)
            return
        if self._pending.half_s is not None:
            self._answer_s = self._pending.half_s
        for r in sorted(self._away):
            if r not in commands:  # the step closes without it while it is away: it missed a step
                membership.lose_away(self, r, f"missed step {engine.step + 1} while away")
        if not engine.live:
            self._finish("every robot was lost")
            return
        for r in engine.live:
            if r not in commands:
                self.missed += 1
                self._event(
                    Event(step=engine.step + 1, name="deadline_missed", robot=r, value=self.step_deadline_s * 1000.0)
                )
        outcome = engine.resolve(commands)
        self._pending = _Pending(step=engine.step + 1, deadline_s=math.inf)  # armed once its feedback is out
        if self.faults.active:
            lost = self.faults.losses_at(self.config.seed, engine.step, engine.live)
            for robot in lost:
                self._lose(robot, 0.0, f"{FAULT_DETAIL} at step {engine.step}")
            if lost:
                t = outcome.tick
                tick = Tick(
                    step=t.step, coverage=t.coverage, live=tuple(engine.live), centre_x=t.centre_x, centre_y=t.centre_y
                )
                feedbacks = tuple(fb for fb in outcome.feedbacks if fb.robot not in lost)
                outcome = StepOutcome(feedbacks, tick, outcome.events)
                if self.faults.respawn:
                    self._respawn.update(lost)
                    self._respawn_deadline_s = self.bus.now() + self.join_timeout_s
        wait_s = self._last_publish_s + self.step_period_s - self.bus.now()
        if wait_s > 0:  # paced: the next feedback goes out when the period is over
            self._timer.set(wait_s, lambda: self._publish(outcome))
            return
        self._publish(outcome)

    def _publish(self, outcome: StepOutcome) -> None:
        """Send the step's feedback, events and tick; arm the step timer."""
        sent = {}
        send = self._send if self._record is not None else self.bus.publish
        contact = self._contact_keys
        for fb in outcome.feedbacks:
            sent[fb.robot] = payload = encode(fb)
            send(contact[fb.robot], payload)
        self._sent = sent
        for ev in outcome.events:
            self._event(ev)
        self._flush_record()
        self.bus.publish(keys.tick(self.run), encode(outcome.tick))
        if self._halt_step is not None and self.engine.step >= self._halt_step:
            self._halt()
            return
        # A replacement awaited (--respawn) is of the swarm: over or all lost is decided when the step closes.
        awaited = self._decide_at_close = bool(self._respawn)
        self._final = self.engine.done and not awaited
        now = self._last_publish_s = self.bus.now()
        p = self._pending
        p.deadline_s = now + self.step_deadline_s
        resend_s = p.every_s = self._resend_delay()
        p.resend_s = now + resend_s
        if not self.engine.live and not awaited:
            self._finish("every robot was lost")
            return
        self._timer.keep_or_set(min(self.step_deadline_s, resend_s), self._on_step_timer)

    def _send(self, key: str, payload: bytes) -> None:
        self.bus.publish(key, payload)
        if self._record is not None:
            self._record.add(key, payload)

    def _resend_delay(self) -> float:
        """How long a step's feedback waits for an answer before it is repeated (scales with the swarm's answers)."""
        return max(self.resend_after_s, min(RESEND_SLACK * self._answer_s, self.step_deadline_s / 2))

    def _event(self, ev: Event) -> None:
        self._flush_record()
        self.bus.publish(keys.world_event(self.run), encode(ev))

    def _flush_record(self) -> None:
        """Before each publication of its own, the world hands the recorder the robots' traffic: a log's order."""
        if self._record is not None:
            self._record.flush()

    def _halt(self) -> None:
        """Stop dead at the planned step of its own death (`--kill world@STEP`): no more feedback, no result;
        the orchestrator kills it on seeing this step's tick, the log's last (lock held)."""
        self.phase = Phase.HALTED
        self._timer.cancel()
        self._flush_record()
        _LOG.info("halted at step %d: --kill world@%s", self.engine.step, self._halt_step)
        self.halted.set()

    def _finish(self, failed: str | None) -> None:
        """Publish the result (`failed`: why the run did not finish) and stop (lock held)."""
        if self.phase in (Phase.DONE, Phase.HALTED):
            return
        self.phase = Phase.DONE
        self._timer.cancel()
        engine = self.engine
        result = result_of(self.run, self.config.policy, self.config.seed, engine, self.missed, failed)
        self.result = result
        name = "run_finished" if failed is None else "run_failed"
        # value: how many answers to the final feedback the world took (a recorder waits for as many)
        answers = len(self._pending.commands) if self._final and failed is None else 0
        self._flush_record()  # the answers the run closed on, before the result
        self.bus.publish(keys.world_result(self.run), encode(result))  # before the end: observers wait for it
        detail = "" if failed is None else reason(failed)[:500]
        end = encode(Event(step=engine.step, name=name, detail=detail, value=float(answers)))
        self.bus.publish(keys.world_event(self.run), end)  # the log's, and every observer's
        self.bus.publish(keys.world_end(self.run), end)  # the agents': they listen to nothing else of the world's
        _LOG.info("%s at step %d%s", name, engine.step, f": {failed}" if failed else "")
        self._intake.flush()
        if self._token is not None:
            self._token.close()  # the agents stop once the world's token is gone (a bus event alone can be forged)
        self.done.set()
