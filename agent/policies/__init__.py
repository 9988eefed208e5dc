"""The policy registry: the one place that lists every built-in policy class.

`make_policy(name, params, walk)` builds a policy with its typed config
(`pvfh_swarm.config.policies`) from a scenario's raw parameter tables: a
built-in from `REGISTRY`, any other name from the installed plugins (entry
points of the group `pvfh_swarm.policies`, loaded only when named).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

from pvfh_swarm.agent.policies.backstep import BackStep
from pvfh_swarm.agent.policies.base import Policy, PolicyBase, PolicyEvent
from pvfh_swarm.agent.policies.none import NoAvoidance
from pvfh_swarm.agent.policies.pvfh import ProbabilisticVFH
from pvfh_swarm.agent.policies.stress import StressBased
from pvfh_swarm.agent.policies.vfh import ConventionalVFH
from pvfh_swarm.agent.walk import MetropolisWalk
from pvfh_swarm.config.policies import (
    BUILTIN_CONFIGS,
    Plugin,
    PluginError,
    check_policy_name,
    load_plugin,
    policy_config,
)
from pvfh_swarm.config.scenario import WalkConfig

__all__ = [
    "POLICY_NAMES",
    "REGISTRY",
    "Policy",
    "PolicyBase",
    "PolicyEvent",
    "check_builds",
    "check_policy",
    "make_policy",
    "policy_class",
]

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
    """The class of policy `name`: a built-in, else the installed plugin of that name, checked.

    Raises:
        ConfigError: an unknown policy; PluginError: a plugin that cannot be used (the config
            layer's checks, `pvfh_swarm.config.policies.check_plugin`, and that it can be built
            on the default walk with its default config).
    """
    builtin = REGISTRY.get(name)
    if builtin is not None:
        return builtin
    return _plugin_class(name)


def check_policy(name: str, flag: str = "--policy", *, scan: bool = True) -> str:
    """Return `name` if it is a policy that can run: `check_policy_name`'s checks, and for a plugin
    that it builds (`policy_class`). Every command that runs policies checks with this before it starts.

    Raises:
        ConfigError: an unknown policy, naming `flag`; PluginError: a plugin that cannot be used.
    """
    check_policy_name(name, flag, scan=scan)
    try:
        policy_class(name)
    except PluginError as exc:
        raise PluginError(exc.plugin, exc.package, exc.problem, flag) from None
    return name


@functools.cache
def _plugin_class(name: str) -> PolicyClass:
    """Plugin `name`'s class, checked by `check_builds` once per process (failures are not remembered)."""
    plugin = load_plugin(name)
    check_builds(plugin)
    cls: PolicyClass = plugin.cls
    return cls


def check_builds(plugin: Plugin) -> None:
    """Build the plugin once on the default walk with its default config, so that one that cannot be
    built fails before a run, not in it.

    Raises:
        PluginError: its constructor raised (named, with what it raised).
    """
    try:
        plugin.cls(MetropolisWalk(WalkConfig()), plugin.config())
    except Exception as exc:  # the plugin's own constructor: whatever it raises
        what = f"{plugin.cls.__module__}.{plugin.cls.__qualname__}"
        raise PluginError(
            plugin.name, plugin.package, f"cannot be built as {what}(walk, config): {type(exc).__name__}: {exc}"
        ) from None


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
