"""`check_bus`: the `Bus` contract (`pvfh_swarm.protocol.bus`) as checks a transport's own tests call.

    from pvfh_swarm.testing import BUS_RULES, check_bus

    def test_my_bus_keeps_the_contract() -> None:
        with MyNetwork() as network:
            check_bus(network.connect)  # every rule, in order; raises on the first breach

    @pytest.mark.parametrize("rule", BUS_RULES, ids=str)  # or one test per rule, each reported
    def test_my_bus(rule) -> None:
        with MyNetwork() as network:
            rule(network.connect)

`connect` is a factory: each call returns one more bus, connected to the same network as
every other it returned (for Zenoh: a client session of one router). A rule makes the
buses it needs (two, sometimes three or four), uses keys under a prefix of its own, and
closes them all before it returns, so rules may run one after the other on one network;
the network itself (a router, a broker) is the caller's to start and stop.

A breach raises `BusContractError` (an `AssertionError`) whose `rule` is the name of the
rule broken, and whose message says what was seen. A rule waits on conditions (a sample
received, a token reported, a reply) for at most `timeout_s`, never sleeps to "wait for
discovery", and takes milliseconds on a bus that keeps the contract; rules about
timeouts take about a second. The rules are for real-time buses, whose callbacks run on
threads of their own: a virtual-time bus (`InMemoryNetwork(virtual_time=True)`) runs
nothing until its caller drives it. Nothing here imports pytest.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pvfh_swarm.testing._bus_calls import CLOSE_RULES, QUERY_RULES, TIMER_RULES
from pvfh_swarm.testing._bus_net import TIMEOUT_S, Breach, BusFactory, Net
from pvfh_swarm.testing._bus_pubsub import PUBSUB_RULES, TOKEN_RULES

__all__ = ["BUS_RULES", "TIMEOUT_S", "BusCheck", "BusContractError", "BusFactory", "BusRule", "check_bus"]


class BusContractError(AssertionError):
    """A bus broke the contract of `pvfh_swarm.protocol.bus`; the message names the rule.

    Attributes:
        rule: The name of the rule broken (a `BusRule.name`).
        detail: What was observed.
    """

    def __init__(self, rule: str, detail: str) -> None:
        super().__init__(f"bus contract, rule {rule!r}: {detail}")
        self.rule = rule
        self.detail = detail


@dataclass(frozen=True, slots=True)
class BusRule:
    """One rule of the bus contract, callable on its own: `rule(connect, timeout_s=...)`.

    Attributes:
        name: The rule's name (also its `str`, for test ids), as `BusContractError.rule` gives it.
        summary: What the rule demands, one sentence.
        body: The check, run on a `Net` of buses from `connect`.
    """

    name: str
    summary: str
    body: Callable[[Net], None]

    def __str__(self) -> str:
        return self.name

    def __call__(self, connect: BusFactory, *, timeout_s: float = TIMEOUT_S) -> None:
        """Check the rule on buses from `connect`; raise `BusContractError` naming it on a breach.

        A bus call that raises where the contract says it must not is a breach too.
        """
        try:
            net = Net(connect, timeout_s)
            try:
                self.body(net)
            except BaseException:
                with contextlib.suppress(Exception):  # the breach is the news, not how closing went after it
                    net.close_all()
                raise
            net.close_all()
        except BusContractError:
            raise
        except Breach as breach:
            raise BusContractError(self.name, str(breach)) from breach
        except Exception as exc:
            raise BusContractError(self.name, f"a bus call raised {exc!r}") from exc


def _rule(body: Callable[[Net], None]) -> BusRule:
    """The rule whose check is `body`: its name is the function's, its summary the docstring's first paragraph."""
    summary = " ".join((body.__doc__ or "").strip().split("\n\n")[0].split())
    return BusRule(body.__name__, summary, body)


BUS_RULES: tuple[BusRule, ...] = tuple(
    _rule(body) for body in (*PUBSUB_RULES, *TOKEN_RULES, *QUERY_RULES, *TIMER_RULES, *CLOSE_RULES)
)
"""Every rule, in the order `check_bus` runs them: pub/sub, tokens, queries, timers, closing."""


@dataclass(frozen=True, slots=True)
class BusCheck:
    """What `check_bus` checked.

    Attributes:
        rules: The names of the rules the bus kept, in the order they ran.
    """

    rules: tuple[str, ...]


def check_bus(connect: BusFactory, *, rules: Sequence[BusRule] = BUS_RULES, timeout_s: float = TIMEOUT_S) -> BusCheck:
    """Check buses from `connect` against every rule in `rules`; raise on the first breach.

    Args:
        connect: Returns one more bus on the network under test at each call (see the module docstring).
        rules: The rules to check (default: all of `BUS_RULES`).
        timeout_s: The longest any one wait may take before it counts as a breach.

    Raises:
        BusContractError: Naming the rule broken and what was seen.
    """
    for rule in rules:
        rule(connect, timeout_s=timeout_s)
    return BusCheck(tuple(rule.name for rule in rules))
