"""The policy registry: the one place that lists every policy.

`make_policy(name, params, walk)` builds a policy with its typed config from a
scenario's raw parameter table (unknown keys and bad values are errors naming
the field).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pvfh_swarm.agent.policies.backstep import BackStep, BackstepConfig
from pvfh_swarm.agent.policies.base import Policy, PolicyBase, PolicyEvent
from pvfh_swarm.agent.policies.none import NoAvoidance, NoneConfig
from pvfh_swarm.agent.policies.pvfh import ProbabilisticVFH, PvfhConfig
from pvfh_swarm.agent.policies.stress import StressBased, StressConfig
from pvfh_swarm.agent.policies.vfh import ConventionalVFH, VfhConfig
from pvfh_swarm.agent.walk import MetropolisWalk
from pvfh_swarm.world.scenario import check_config

__all__ = ["REGISTRY", "Policy", "PolicyBase", "PolicyEvent", "PolicySpec", "make_policy", "policy_config"]


@dataclass(frozen=True, slots=True)
class PolicySpec:
    """A registered policy: its class, its config class, its scenario table."""

    cls: Callable[[MetropolisWalk, Any], PolicyBase]
    config: type[Any]
    section: str | None


REGISTRY: dict[str, PolicySpec] = {
    NoAvoidance.name: PolicySpec(NoAvoidance, NoneConfig, None),
    BackStep.name: PolicySpec(BackStep, BackstepConfig, None),
    StressBased.name: PolicySpec(StressBased, StressConfig, "stress"),
    ConventionalVFH.name: PolicySpec(ConventionalVFH, VfhConfig, "vfh"),
    ProbabilisticVFH.name: PolicySpec(ProbabilisticVFH, PvfhConfig, "pvfh"),
}
POLICY_NAMES = tuple(REGISTRY)


def policy_config(name: str, policy_params: Mapping[str, Mapping[str, Any]]) -> Any:
    """The typed config of policy `name` from a scenario's policy tables.

    Raises:
        ValueError: unknown policy, or a bad key/value in its table (named).
    """
    if name not in REGISTRY:
        raise ValueError(f"unknown policy {name!r}; known: {', '.join(POLICY_NAMES)}")
    spec = REGISTRY[name]
    table = policy_params.get(spec.section, {}) if spec.section else {}
    return check_config(spec.config, table, spec.section or name)


def make_policy(name: str, policy_params: Mapping[str, Mapping[str, Any]], walk: MetropolisWalk) -> PolicyBase:
    """Build policy `name` on `walk`, with its config from `policy_params`."""
    return REGISTRY[name].cls(walk, policy_config(name, policy_params))
