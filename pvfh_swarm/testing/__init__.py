"""The project's own checks, shipped for a plugin's or an extension's tests (as `trio.testing` is).

    from pvfh_swarm.testing import check_policy
    from my_policy import MyPolicy

    def test_my_policy_keeps_the_contract() -> None:
        check_policy(MyPolicy)

`check_policy(cls)` is the policy contract of docs/PLUGINS.md (`pvfh_swarm.testing.policy`):
the built-ins and examples/policy-plugin are held to it in this repository's suite.
"""

from __future__ import annotations

from pvfh_swarm.testing.policy import FORBIDDEN_IMPORTS, PolicyCheck, PolicyContractError, check_policy, policy_sources

__all__ = ["FORBIDDEN_IMPORTS", "PolicyCheck", "PolicyContractError", "check_policy", "policy_sources"]
