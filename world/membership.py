"""Who is in a run, for the world node: robots that join, leave, are away within their grace, reconnect
or rejoin (docs/PROTOCOL.md, "Membership").

Functions of the node (its methods `_on_join`, `_on_leave`, ...), called with its lock held or,
for the token callbacks, taking it.
"""

from __future__ import annotations

import contextlib
import logging
import math
from enum import Enum
from typing import TYPE_CHECKING

from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import DecodeError, decoder, encode
from pvfh_swarm.protocol.handles import BusClosedError, Handle
from pvfh_swarm.protocol.messages import Event

if TYPE_CHECKING:
    from pvfh_swarm.world.node import WorldNode

_LOG = logging.getLogger("pvfh_swarm.world")


class Phase(Enum):
    """The world's lifecycle states."""

    JOINING = "joining"
    RUNNING = "running"
    HALTED = "halted"
    DONE = "done"


def on_join(node: WorldNode, key: str) -> None:
    with node._lock:
        if key in node.wait_for:
            node._present.add(key)
            node._start_if_ready()
            return
        robot = keys.robot_of(key)
        if robot is None or robot not in node.expected:
            _LOG.info("ignoring liveliness token %s: not one of this run's robots", key)
            return
        if robot in node._joined and robot not in node._respawn:
            return  # reported again (by a second watcher, `rewatch`'s): nothing has changed
        node._joined.add(robot)
        node._last_seen_s[robot] = node.bus.now()
        if robot in node._away:
            node._reconnected(robot)
            return
        _LOG.info("robot %d joined", robot)
        node._event(Event(step=node.engine.step, name="robot_joined", robot=robot))
        if node.phase is Phase.JOINING:
            node._start_if_ready()
        elif node.phase is Phase.RUNNING and not node.engine.is_live(robot):
            if node.faults.respawn:
                node._rejoin(robot)
            else:
                _LOG.info("robot %d is back after its loss: it stays lost (no --respawn)", robot)


def on_leave(node: WorldNode, key: str) -> None:
    with node._lock:
        if key in node.wait_for:
            if key not in node._present:
                return  # reported again (by the other watcher while `rewatch` has two)
            node._present.discard(key)
            if node.phase is Phase.RUNNING:
                node._finish(f"{key} left: nobody records the run any more")
            elif node.phase is Phase.JOINING:
                _LOG.info("observer %s's token went before the start: the tokens are asked for again", key)
                schedule_rewatch(node)
            return
        robot = keys.robot_of(key)
        if robot is None or robot not in node.expected or robot not in node._joined:
            return  # not ours, or reported again (by the other watcher while `rewatch` has two)
        node._joined.discard(robot)
        if node.phase is Phase.JOINING:
            _LOG.info("robot %d's token went before the start: the tokens are asked for again", robot)
            schedule_rewatch(node)
        elif node.phase is Phase.RUNNING and node.engine.is_live(robot):
            now = node.bus.now()
            silent_ms = (now - node._last_seen_s.get(robot, now)) * 1000.0
            if node.grace_s <= 0:
                node._lose(robot, silent_ms, "liveliness")
                if node._ready(now):
                    node._advance()
                return
            node._away[robot] = (now, silent_ms)
            step, grace = node.engine.step, node.grace_s
            _LOG.info("robot %d's token went at step %d: lost unless back within %s s", robot, step, grace)
            node.bus.call_later(node.grace_s, lambda: node._locked(node._grace_over, robot, now))
            schedule_rewatch(node, min(REWATCH_S, grace / 2))  # a token still there is found within the grace


REWATCH_S = 1.0
"""How long after a robot's token went the world asks the bus again which robots' tokens are alive (while
joining; in the run, within half the grace), and how often again while one is still missing or away.

A token can be reported gone while it is alive: a session of a loaded machine whose lease ran out
reconnects through another router of a mesh, and the route's change reached the world as a leave with
no join after it (a fresh-clone CI run: 14 of 150 robots, who then failed the run's join timeout). A
new watcher is told every token alive now, so asking again finds them (joined, or back from away
within the grace); the old watcher goes."""


def schedule_rewatch(node: WorldNode, delay_s: float = REWATCH_S) -> None:
    """Ask again in `delay_s` unless an ask is due sooner (lock held); an ask due later is dropped."""
    at = node.bus.now() + delay_s
    if node._rewatch_at <= at:
        return
    with contextlib.suppress(BusClosedError):  # closing: nobody to ask for
        node.bus.call_later(delay_s, lambda: node._rewatch(at))
        node._rewatch_at = at


def _missing(node: WorldNode) -> bool:
    """Whether a robot is missing that asking again could find: not joined yet, or away (lock held)."""
    if node._robot_watch is None:
        return False  # closed
    if node.phase is Phase.JOINING:
        return not node._joined >= node.expected
    return node.phase is Phase.RUNNING and bool(node._away)


def _observers_missing(node: WorldNode) -> list[str]:
    """The awaited observers' token keys not there while the world waits for the swarm (lock held).

    In the run one that goes fails it at once (what it missed meanwhile is not in its log), so only
    before the start is an observer asked for again."""
    if node._robot_watch is None or node.phase is not Phase.JOINING:
        return []  # closed, or past the start
    return sorted(node.wait_for - node._present)


def rewatch(node: WorldNode, at: float) -> None:
    """While a robot or, before the start, an awaited observer is missing, replace the watcher of its
    tokens by a new one (on a bus thread).

    `at`: when this ask was due; one overtaken by an earlier ask (`schedule_rewatch`) does nothing.
    A new watcher reports every token alive now (`on_join` of those already there does nothing);
    the old one is closed outside the lock, since closing waits for a callback of its that may be
    waiting for the lock. Asked again in `REWATCH_S` while one is still missing, or if the bus
    could not declare a new watcher.
    """
    with node._lock:
        if at != node._rewatch_at:
            return
        node._rewatch_at = math.inf
        robots, observers = _missing(node), _observers_missing(node)
        if not robots and not observers:
            return
    try:
        new = _watch_again(node, robots, observers)
    except BusClosedError:
        return
    except Exception as exc:  # a busy router: ask again later
        _LOG.warning("asking for the tokens again: %s", exc)
        with node._lock:
            schedule_rewatch(node)
        return
    # While the node is open a new watcher replaces the old even if what was missing is back meanwhile (its
    # join reported by the new one): the old one told of a leave of a token still alive, and may never tell
    # of that token's real leave. Closed meanwhile: the new one goes.
    old: list[Handle] = []
    with node._lock:
        robot_watch = new.pop(None, None)
        if robot_watch is not None:
            if node._robot_watch is not None:
                robot_watch, node._robot_watch = node._robot_watch, robot_watch
            old.append(robot_watch)
        for key, watch in new.items():
            if key in node._observer_watch:
                watch, node._observer_watch[key] = node._observer_watch[key], watch
            old.append(watch)
        if _missing(node) or _observers_missing(node):
            schedule_rewatch(node)
    for h in old:
        h.close()


def _watch_again(node: WorldNode, robots: bool, observers: list[str]) -> dict[str | None, Handle]:
    """New watchers: of the robots' tokens (key None) if `robots`, and of each observer's in `observers`;
    if the bus refuses one, those already made are closed and its error raised."""
    new: dict[str | None, Handle] = {}
    try:
        if robots:
            _LOG.debug("asking the bus again for the robots' tokens")
            new[None] = node.bus.watch_tokens(keys.alive_robots(node.run), node._on_join, node._on_leave)
        for key in observers:
            _LOG.debug("asking the bus again for observer %s's token", key)
            new[key] = node.bus.watch_tokens(key, node._on_join, node._on_leave)
    except BaseException:
        for h in new.values():
            h.close()
        raise
    return new


EXITED_DETAIL = "exited"
"""`robot_lost` detail of a robot whose agent process the orchestrator saw end (`robot_exited`)."""
_EVENT = decoder(Event)


def on_orchestrator_event(node: WorldNode, key: str, payload: bytes) -> None:
    """The orchestrator saw a robot's agent process end (`robot_exited`): lose it now, grace or not.

    A process that has ended cannot fail over, so waiting out its grace would only hold
    the step. Anything else on the key (`robot_killed`, `world_killed`) is the log's.
    """
    del key
    try:
        ev = _EVENT.decode(payload)
    except DecodeError:
        return  # not the orchestrator's (whose events always decode): its log keeps it, nothing else does
    if ev.name != "robot_exited":
        return
    with node._lock:
        robot = ev.robot
        if node.phase is not Phase.RUNNING or not node.engine.is_live(robot):
            return  # lost already (by its token's grace, its plan or a bad move), or not one of ours
        _LOG.info("robot %d: %s", robot, ev.detail)
        if robot in node._away:
            _, silent_ms = node._away.pop(robot)
        else:
            now = node.bus.now()
            silent_ms = (now - node._last_seen_s.get(robot, now)) * 1000.0
        node._lose(robot, silent_ms, f"{EXITED_DETAIL}: {ev.detail}"[:500])
        if node._ready(node.bus.now()):
            node._advance()


def lose(node: WorldNode, robot: int, value: float, detail: str) -> None:
    node._away.pop(robot, None)  # lost by plan while away: its grace is over
    node.engine.remove(robot)
    _LOG.info("robot %d lost at step %d (%s)", robot, node.engine.step, detail)
    node._event(Event(step=node.engine.step, name="robot_lost", robot=robot, value=value, detail=detail))


def grace_over(node: WorldNode, robot: int, since: float) -> None:
    """The grace of a robot whose token went at `since` is over: lost, unless it came back meanwhile."""
    away = node._away.get(robot)
    if away is None or away[0] != since or node.phase is not Phase.RUNNING:
        return
    lose_away(node, robot, f"liveliness: not back within {node.grace_s} s")
    if node._ready(node.bus.now()):
        node._advance()


def lose_away(node: WorldNode, robot: int, why: str) -> None:
    since, silent_ms = node._away.pop(robot)
    _LOG.info("robot %d away since %.3f s: %s", robot, since, why)
    node._lose(robot, silent_ms, "liveliness")


def reconnected(node: WorldNode, robot: int) -> None:
    """An away robot's token is back within the grace, no step missed: as if it never went."""
    since, _ = node._away.pop(robot)
    away_ms = (node.bus.now() - since) * 1000.0
    _LOG.info("robot %d reconnected at step %d after %.0f ms", robot, node.engine.step, away_ms)
    node._event(Event(step=node.engine.step, name="robot_joined", robot=robot, value=away_ms, detail="reconnected"))
    payload, p = node._sent.get(robot), node._pending
    if payload is not None and robot not in p.commands and math.isfinite(p.deadline_s):  # its feedback is out
        node.resent += 1  # the feedback may have gone while it was away: repeat it now, not at the next resend
        node._send(node._contact_keys[robot], payload)


def rejoin(node: WorldNode, robot: int) -> None:
    """A lost robot's token is back (a respawned process): it continues from its last pose."""
    if robot not in node.engine.x:
        return
    node.engine.add(robot)
    node._respawn.discard(robot)
    _LOG.info("robot %d rejoined at step %d", robot, node.engine.step)
    node._event(Event(step=node.engine.step, name="robot_respawned", robot=robot))
    payload = encode(node.engine.feedback_for(robot, executed=False))
    node._sent[robot] = payload
    node._send(node._contact_keys[robot], payload)
    p = node._pending
    p.deadline_s = max(p.deadline_s, node.bus.now() + node.step_deadline_s)  # time to answer
