"""The policy registry: the one place that lists every built-in policy class.

`make_policy(name, params, walk)` builds a policy with its typed config
(`pvfh_swarm.config.policies`) from a scenario's raw parameter tables: a
built-in from `REGISTRY`, any other name from the installed plugins (entry
points of the group `pvfh_swarm.policies`, loaded only when named).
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
from pvfh_swarm.config.policies import BUILTIN_CONFIGS, PluginError, load_plugin, policy_config

__all__ = ["POLICY_NAMES", "REGISTRY", "Policy", "PolicyBase", "PolicyEvent", "make_policy", "policy_class"]

PolicyClass = Callable[[MetropolisWalk, Any], PolicyBase]

REGISTRY: dict[str, PolicyClass] = {
    NoAvoidance.name: NoAvoidance,
    BackStep.name: BackStep,
    StressBased.name: StressBased,
    ConventionalVFH.name: ConventionalVFH,
    ProbabilisticVFH.name: ProbabilisticVFH,
}
"""Built-in policy name to class; the names are the config layer's (`BUILTIN_CONFIGS`)."""
POLICY_NAMES = tuple(REGISTRY)
"""The built-in policy names (plugins: `pvfh_swarm.config.policies.installed_plugins`)."""
assert set(REGISTRY) == set(BUILTIN_CONFIGS), "every policy has a config and every config a policy"


def policy_class(name: str) -> PolicyClass:
    """The class of policy `name`: a built-in, else the installed plugin of that name.

    Raises:
        ConfigError: an unknown policy; PluginError: a plugin that cannot be used.
    """
    builtin = REGISTRY.get(name)
    if builtin is not None:
        return builtin
    cls: PolicyClass = load_plugin(name).cls
    return cls


def make_policy(name: str, policy_params: Mapping[str, Mapping[str, Any]], walk: MetropolisWalk) -> PolicyBase:
    """Build policy `name` on `walk`, with its config from `policy_params`.

    Raises:
        ConfigError: an unknown policy, or a bad value in its table; PluginError: a plugin that
            cannot be used (or whose constructor fails), naming it and its package.
    """
    config = policy_config(name, policy_params)
    cls = policy_class(name)
    if name in REGISTRY:
        return cls(walk, config)
    try:
        return cls(walk, config)
    except Exception as exc:  # a plugin's constructor: whatever it raises, named
        plugin = load_plugin(name)
        raise PluginError(name, plugin.package, f"cannot be built: {type(exc).__name__}: {exc}") from None
