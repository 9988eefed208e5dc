"""The policy registry: the one place that lists every policy class.

`make_policy(name, params, walk)` builds a policy with its typed config
(`pvfh_swarm.config.policies`) from a scenario's raw parameter tables.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from pvfh_swarm.agent.policies.backstep import BackStep
from pvfh_swarm.agent.policies.base import Policy, PolicyBase, PolicyEvent
from pvfh_swarm.agent.policies.none import NoAvoidance
from pvfh_swarm.agent.policies.pvfh import ProbabilisticVFH
from pvfh_swarm.agent.policies.stress import StressBased
from pvfh_swarm.agent.policies.vfh import ConventionalVFH
from pvfh_swarm.agent.walk import MetropolisWalk
from pvfh_swarm.config.policies import BUILTIN_CONFIGS, policy_config

__all__ = ["POLICY_NAMES", "REGISTRY", "Policy", "PolicyBase", "PolicyEvent", "make_policy"]

PolicyClass = Callable[[MetropolisWalk, Any], PolicyBase]

REGISTRY: dict[str, PolicyClass] = {
    NoAvoidance.name: NoAvoidance,
    BackStep.name: BackStep,
    StressBased.name: StressBased,
    ConventionalVFH.name: ConventionalVFH,
    ProbabilisticVFH.name: ProbabilisticVFH,
}
"""Policy name to class; the names are the config layer's (`BUILTIN_CONFIGS`)."""
POLICY_NAMES = tuple(REGISTRY)
assert set(REGISTRY) == set(BUILTIN_CONFIGS), "every policy has a config and every config a policy"


def make_policy(name: str, policy_params: Mapping[str, Mapping[str, Any]], walk: MetropolisWalk) -> PolicyBase:
    """Build policy `name` on `walk`, with its config from `policy_params`.

    Raises:
        ConfigError: an unknown policy, or a bad value in its table.
    """
    config = policy_config(name, policy_params)
    return REGISTRY[name](walk, config)
