"""The project's own checks, shipped for a plugin's or an extension's tests (as `trio.testing` is).

    from pvfh_swarm.testing import check_policy
    from my_policy import MyPolicy

    def test_my_policy_keeps_the_contract() -> None:
        check_policy(MyPolicy)

`check_policy(cls)` is the policy contract of docs/PLUGINS.md (`pvfh_swarm.testing.policy`):
the built-ins and examples/policy-plugin are held to it in this repository's suite.

`check_bus(connect)` is the `Bus` contract of `pvfh_swarm.protocol.bus` (`pvfh_swarm.testing.bus`),
for a transport's own tests; `BUS_RULES` are its rules, each callable on its own. InMemoryBus
and ZenohBus are held to it in this repository's suite (docs/API.md).
"""

from __future__ import annotations

from pvfh_swarm.testing.bus import BUS_RULES, BusCheck, BusContractError, BusFactory, BusRule, check_bus
from pvfh_swarm.testing.policy import FORBIDDEN_IMPORTS, PolicyCheck, PolicyContractError, check_policy, policy_sources

__all__ = [
    "BUS_RULES",
    "FORBIDDEN_IMPORTS",
    "BusCheck",
    "BusContractError",
    "BusFactory",
    "BusRule",
    "PolicyCheck",
    "PolicyContractError",
    "check_bus",
    "check_policy",
    "policy_sources",
]
