"""Policy configs: one frozen dataclass per policy, read from the scenario table named after it.

Defaults are SPEC section 3's; each number carries its valid range. This is
the config layer: world, orchestrator and agents all validate a scenario's
policy tables here (the world and the orchestrator refuse a bad `--set
pvfh.sectors=-5` before any agent starts), and the agent's policy classes
(`pvfh_swarm.agent.policies`) are built from these configs.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pvfh_swarm.config.fields import ConfigError, Range, Where, check_config
from pvfh_swarm.config.scenario import MAX_LENGTH_M

Length = Annotated[float, Range(gt=0.0, le=MAX_LENGTH_M)]
Distance = Annotated[float, Range(ge=0.0, le=MAX_LENGTH_M)]
Sectors = Annotated[int, Range(ge=1, le=3600)]


@dataclass(frozen=True, slots=True)
class NoneConfig:
    """`none` has no parameters."""


@dataclass(frozen=True, slots=True)
class BackstepConfig:
    """`backstep` has no parameters."""


@dataclass(frozen=True, slots=True)
class StressConfig:
    """Parameters of the stress-based policy (TOML table `[stress]`)."""

    a: Annotated[float, Range(ge=0.0, le=1000.0)] = 0.5
    """A(N) = 1 + a * N (Eq. 1), SPEC `stress_a`."""
    a_max: Annotated[float, Range(ge=1.0, le=1000.0)] = 5.0
    """Cap on A(N), SPEC `stress_a_max`."""
    b: Annotated[float, Range(ge=0.0, le=1.0)] = 0.1
    """B(N) = b * N (Eqs. 2-3), SPEC `stress_b`."""
    p_min: Annotated[float, Range(ge=0.0, le=0.5)] = 0.05
    """p_left and p_right are kept in [p_min, 1 - p_min]."""
    turn_deg: Annotated[float, Range(ge=0.0, le=360.0)] = 120.0
    """Turn relative to the obstacle's bearing (the paper's +-120 deg)."""
    reset_after_steps: Annotated[int, Range(ge=1, le=1_000_000)] = 3
    """Contact-free steps after which every counter and p reset."""


@dataclass(frozen=True, slots=True)
class VfhConfig:
    """Parameters of the conventional VFH (TOML table `[vfh]`)."""

    sectors: Sectors = 72
    """Number of polar sectors (5 deg each), SPEC `vfh_sectors`."""
    window_m: Length = 3.0
    """Points farther than this do not count, SPEC `vfh_window`."""
    smoothing_l: Annotated[int, Range(ge=1, le=1800)] = 5
    """Smoothing half-width l (Borenstein & Koren 1991)."""
    known_radius_m: Distance = 0.3
    """Contacts within this of a recorded point raise its certainty instead."""


@dataclass(frozen=True, slots=True)
class PvfhConfig:
    """Parameters of p-VFH (TOML table `[pvfh]`)."""

    sectors: Sectors = 36
    """n, SPEC `pvfh_sectors`."""
    known_radius_m: Distance = 0.3
    """A contact within this of a recorded point is known, SPEC `known_radius`."""
    spread_deg: Annotated[float, Range(ge=0.0, le=180.0)] = 0.0
    """Also update sectors within this angle of the bearing, SPEC `pvfh_spread_deg`."""
    known: Literal["backstep", "explore"] = "backstep"
    """Avoidance behaviour on a known contact, SPEC `pvfh_known`."""
    scope: Literal["always", "on_contact"] = "always"
    """Which headings are drawn from p, SPEC `pvfh_scope`."""
    kernel: Literal["paper", "decay"] = "paper"
    """Eq. 4's K(d*): exp(d*) ("paper") or exp(-d*/decay_lambda_m), SPEC `pvfh_kernel`."""
    decay_lambda_m: Length = 1.0
    """Length scale of the "decay" kernel."""


@dataclass(frozen=True, slots=True)
class PolicyConfigSpec:
    """A policy's config: its class and the scenario table it is read from (None: no table)."""

    config: type[Any]
    section: str | None


BUILTIN_CONFIGS: Mapping[str, PolicyConfigSpec] = {
    "none": PolicyConfigSpec(NoneConfig, None),
    "backstep": PolicyConfigSpec(BackstepConfig, None),
    "stress": PolicyConfigSpec(StressConfig, "stress"),
    "vfh": PolicyConfigSpec(VfhConfig, "vfh"),
    "pvfh": PolicyConfigSpec(PvfhConfig, "pvfh"),
}
"""The built-in policies' configs, by policy name."""
BUILTIN_POLICIES = tuple(BUILTIN_CONFIGS)
"""The built-in policy names."""


def policy_sections() -> tuple[str, ...]:
    """The scenario tables that hold policy parameters."""
    return tuple(spec.section for spec in BUILTIN_CONFIGS.values() if spec.section)


def check_policy_name(name: str, flag: str = "--policy") -> str:
    """Return `name` if it is a known policy, else raise naming `flag` and the known names.

    Raises:
        ConfigError: an unknown policy.
    """
    if name not in BUILTIN_CONFIGS:
        raise ConfigError(f"{flag} {name!r}: expected one of {', '.join(BUILTIN_POLICIES)}")
    return name


def policy_config(name: str, policy_params: Mapping[str, Mapping[str, Any]], where: Where | None = None) -> Any:
    """The typed config of policy `name` from a scenario's policy tables.

    Raises:
        ConfigError: an unknown policy, or a bad key or value in its table (named).
    """
    spec = BUILTIN_CONFIGS[check_policy_name(name, "policy")]
    if spec.section is None:
        return spec.config()
    return check_config(spec.config, policy_params.get(spec.section, {}), spec.section, where)


def validate_policy_tables(data: Mapping[str, Any], where: Where) -> dict[str, dict[str, Any]]:
    """Every policy table of parsed scenario `data`, each checked against its policy's config.

    Returns:
        The raw tables by section name (the policies build their configs from them).

    Raises:
        ConfigError: a table that is not a table, or a bad key or value (named, with its line).
    """
    out: dict[str, dict[str, Any]] = {}
    for name, spec in BUILTIN_CONFIGS.items():
        section = spec.section
        if section is None or section not in data:
            continue
        if not isinstance(data[section], dict):
            raise where.child(section).error("a table", data[section])
        out[section] = dict(data[section])
        policy_config(name, out, where)
    return out
