"""Policy names and configs: one frozen config class per policy, read from the scenario table named after it.

A built-in policy's config is a msgspec Struct, a plugin's a frozen dataclass (docs/PLUGINS.md).

Defaults are docs/MODEL.md's; each number carries its valid range. This is
the config layer: world, orchestrator and agents all validate a scenario's
policy tables here (the world and the orchestrator refuse a bad `--set
pvfh.sectors=-5` before any agent starts), and the agent's policy classes
(`pvfh_swarm.agent.policies`) are built from these configs.

A policy name is looked up in the built-ins first, then among the installed
plugins: entry points of the group `pvfh_swarm.policies` (entry-point name =
policy name, value = the class, docs/PLUGINS.md). A plugin's `Config` is read
from the scenario table named after it, validated like a built-in's. The
entry points are read only for a name or a table no built-in knows (reading
them and loading a plugin costs a robot process about 17 ms on a quiet 2-core
machine, most of it importing importlib.metadata), and a plugin is imported
only when it is named.
"""

from __future__ import annotations

import functools
import typing
from collections.abc import Iterable, Mapping, Sequence
from typing import Annotated, Any, Literal

from msgspec import Struct

from pvfh_swarm.config.fields import ConfigError, Range, Where, check_config, config_fields, convert
from pvfh_swarm.config.scenario import MAX_LENGTH_M
from pvfh_swarm.protocol.keys import shown

POLICY_BASE_MODULE = "pvfh_swarm.agent.policies.base"
"""Where the agent layer defines `PolicyBase`, every policy's base class (checked by `check_plugin`)."""

Length = Annotated[float, Range(gt=0.0, le=MAX_LENGTH_M)]
Distance = Annotated[float, Range(ge=0.0, le=MAX_LENGTH_M)]
Sectors = Annotated[int, Range(ge=1, le=3600)]


class NoneConfig(Struct, frozen=True):
    """`none` has no parameters."""


class BackstepConfig(Struct, frozen=True):
    """`backstep` has no parameters."""


class StressConfig(Struct, frozen=True):
    """Parameters of the stress-based policy (TOML table `[stress]`)."""

    a: Annotated[float, Range(ge=0.0, le=1000.0)] = 0.5
    """A(N) = 1 + a * N (Eq. 1), short name `stress_a`."""
    a_max: Annotated[float, Range(ge=1.0, le=1000.0)] = 5.0
    """Cap on A(N), short name `stress_a_max`."""
    b: Annotated[float, Range(ge=0.0, le=1.0)] = 0.1
    """B(N) = b * N (Eqs. 2-3), short name `stress_b`."""
    p_min: Annotated[float, Range(ge=0.0, le=0.5)] = 0.05
    """p_left and p_right are kept in [p_min, 1 - p_min]."""
    turn_deg: Annotated[float, Range(ge=0.0, le=360.0)] = 120.0
    """Turn relative to the obstacle's bearing (the paper's +-120 deg)."""
    reset_after_steps: Annotated[int, Range(ge=1, le=1_000_000)] = 3
    """Contact-free steps after which every counter and p reset."""


class VfhConfig(Struct, frozen=True):
    """Parameters of the conventional VFH (TOML table `[vfh]`)."""

    sectors: Sectors = 72
    """Number of polar sectors (5 deg each), short name `vfh_sectors`."""
    window_m: Length = 3.0
    """Points farther than this do not count, short name `vfh_window`."""
    smoothing_l: Annotated[int, Range(ge=1, le=1800)] = 5
    """Smoothing half-width l (Borenstein & Koren 1991)."""
    known_radius_m: Distance = 0.3
    """Contacts within this of a recorded point raise its certainty instead."""


class PvfhConfig(Struct, frozen=True):
    """Parameters of p-VFH (TOML table `[pvfh]`)."""

    sectors: Sectors = 36
    """n, short name `pvfh_sectors`."""
    known_radius_m: Distance = 0.3
    """A contact within this of a recorded point is known, short name `known_radius`."""
    spread_deg: Annotated[float, Range(ge=0.0, le=180.0)] = 0.0
    """Also update sectors within this angle of the bearing, short name `pvfh_spread_deg`."""
    known: Literal["backstep", "explore"] = "backstep"
    """Avoidance behaviour on a known contact, short name `pvfh_known`."""
    scope: Literal["always", "on_contact"] = "always"
    """Which headings are drawn from p, short name `pvfh_scope`."""
    kernel: Literal["paper", "decay"] = "paper"
    """Eq. 4's K(d*): exp(d*) ("paper") or exp(-d*/decay_lambda_m), short name `pvfh_kernel`."""
    decay_lambda_m: Length = 1.0
    """Length scale of the "decay" kernel."""


class NoConfig(Struct, frozen=True):
    """The config of a plugin that sets no `Config`: no parameters."""


class PolicyConfigSpec(Struct, frozen=True):
    """A policy's config: its class, the scenario table it is read from (None: no table), its package.

    Attributes:
        config: The config class the policy is built with (a Struct; a plugin's frozen dataclass).
        section: The scenario table holding its fields (None: the policy has none).
        package: The distribution a plugin comes from; None for a built-in.
    """

    config: type[Any]
    section: str | None
    package: str | None = None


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
ENTRY_POINT_GROUP = "pvfh_swarm.policies"
"""The entry-point group policy plugins register in (name = policy name, value = "module:Class")."""


# ---------------------------------------------------------------- plugins


class PluginError(ConfigError):
    """A policy plugin that cannot be used; the message names the plugin and its package.

    Attributes:
        plugin: The plugin's (entry point's) name.
        package: The distribution that installed it.
        problem: What is wrong with it.
    """

    def __init__(self, plugin: str, package: str, problem: str, context: str = "") -> None:
        message = f"policy plugin {plugin!r} (package {package}): {problem}"
        super().__init__(f"{context}: {message}" if context else message)
        self.plugin = plugin
        self.package = package
        self.problem = problem


class PluginEntry(Struct, frozen=True):
    """An installed plugin's entry point, not loaded.

    Attributes:
        name: The policy name (the entry point's name).
        package: The distribution that installed it.
        value: What it points at, "module:Class".
    """

    name: str
    package: str
    value: str


class Plugin(Struct, frozen=True):
    """A policy plugin, loaded and checked: a `PolicyBase` subclass, built as `cls(walk, config)`.

    Attributes:
        name: The policy name.
        package: The distribution that installed it.
        cls: The policy class.
        config: Its config class (`cls.Config`, or `NoConfig`).
    """

    name: str
    package: str
    cls: type[Any]
    config: type[Any]


@functools.cache
def installed_plugins() -> tuple[PluginEntry, ...]:
    """Every entry point of the plugin group, sorted by name (read once per process); nothing is imported."""
    from importlib.metadata import entry_points  # not free: only when a name is not a built-in

    out = [
        PluginEntry(ep.name, ep.dist.name if ep.dist is not None else "<unknown package>", ep.value)
        for ep in entry_points(group=ENTRY_POINT_GROUP)
    ]
    return tuple(sorted(out, key=lambda e: (e.name, e.package)))


def check_no_shadowing(entries: Sequence[PluginEntry] | None = None) -> None:
    """Refuse an installed plugin named like a built-in (built-ins are found first: it would never run).

    Args:
        entries: The installed plugins (read if None).

    Raises:
        PluginError: naming the plugin and its package.
    """
    for e in installed_plugins() if entries is None else entries:
        if e.name in BUILTIN_CONFIGS:
            raise PluginError(
                e.name,
                e.package,
                "has the name of a built-in policy, which is always found first; rename its entry point",
            )


@functools.cache
def load_plugin(name: str) -> Plugin:
    """Plugin `name`: its entry point loaded and checked (once per process; failures are not remembered).

    Raises:
        ConfigError: no installed plugin of that name (the message lists built-ins and plugins).
        PluginError: the plugin cannot be imported, is not a `PolicyBase` subclass named `name`,
            has a bad `Config`, or an installed plugin has a built-in's name.
    """
    from importlib.metadata import EntryPoint

    if name in BUILTIN_CONFIGS:
        raise ConfigError(f"{name!r} is a built-in policy, not a plugin")
    entries = installed_plugins()
    found = [e for e in entries if e.name == name]
    if not found:
        plugins = sorted({e.name for e in entries if e.name not in BUILTIN_CONFIGS})
        more = f", or an installed policy plugin: {', '.join(plugins)}" if plugins else " (no policy plugin installed)"
        raise ConfigError(f"expected one of {', '.join(BUILTIN_POLICIES)}{more}")
    if len(found) > 1:
        packages = " and ".join(e.package for e in found)
        raise PluginError(name, packages, "is installed by more than one package; uninstall all but one")
    entry = found[0]
    try:
        cls = EntryPoint(entry.name, entry.value, ENTRY_POINT_GROUP).load()
    except Exception as exc:  # whatever the plugin's import raises: report it, naming the plugin
        raise PluginError(name, entry.package, f"cannot import {entry.value}: {type(exc).__name__}: {exc}") from None
    plugin = check_plugin(name, entry.package, cls)
    check_no_shadowing(entries)
    return plugin


def check_plugin(name: str, package: str, cls: object) -> Plugin:
    """`cls`, loaded from plugin `name`'s entry point, checked as far as the config layer can.

    What a scenario needs of a plugin is checked here: its class is a policy class named `name`
    and its `Config` can be read from a table. That it can be built on a walk is the agent
    layer's check (`pvfh_swarm.agent.policies.policy_class`), made by every command that runs
    policies before anything starts.

    Raises:
        PluginError: `cls` is not a `PolicyBase` subclass, its `name` is not `name`, or its `Config`
            is not a frozen dataclass whose every field has a valid default of a type a scenario
            table can hold.
    """
    what = f"{getattr(cls, '__module__', '?')}.{getattr(cls, '__qualname__', repr(cls))}"
    if not (isinstance(cls, type) and any(_is_policy_base(c) for c in cls.__mro__)):
        raise PluginError(name, package, f"{what} is not a subclass of pvfh_swarm.policy.PolicyBase")
    if getattr(cls, "name", None) != name:
        raise PluginError(
            name, package, f"{what} sets name = {getattr(cls, 'name', None)!r}; it must be the entry point's name"
        )
    return Plugin(name, package, cls, _plugin_config(cls, name, package))


def _is_policy_base(c: type) -> bool:
    """Whether `c` is the agent layer's `PolicyBase`, known by its place: the class hierarchy is the
    agent's, and this layer reads it without importing the agent (which the plugin has imported)."""
    return c.__module__ == POLICY_BASE_MODULE and c.__qualname__ == "PolicyBase"


def _plugin_config(cls: type[Any], name: str, package: str) -> type[Any]:
    """The plugin's `Config` (or `NoConfig`), checked: a frozen dataclass whose every default is valid."""
    config = getattr(cls, "Config", None)
    if config is None:
        return NoConfig
    import dataclasses  # only for a plugin's Config: a robot of the built-in policies never imports it

    params = getattr(config, "__dataclass_params__", None)  # what @dataclass(frozen=...) was given
    if not (isinstance(config, type) and dataclasses.is_dataclass(config)) or params is None or not params.frozen:
        raise PluginError(name, package, f"its Config must be a frozen dataclass, got {config!r}")
    try:
        hints = typing.get_type_hints(config, include_extras=True)
    except Exception as exc:  # an annotation that does not resolve
        raise PluginError(name, package, f"its Config's annotations do not resolve: {exc}") from None
    where = Where(f"{cls.__module__}.{cls.__qualname__}.Config", "").child(name)
    for f in dataclasses.fields(config):
        if f.default is dataclasses.MISSING:
            raise PluginError(name, package, f"Config field {f.name!r} needs a default (a plain value)")
        try:
            convert(f.default, hints[f.name], where.child(f.name))
        except TypeError:
            raise PluginError(
                name, package, f"Config field {f.name!r} has type {hints[f.name]!r}, which a scenario table cannot hold"
            ) from None
        except ConfigError as exc:
            raise PluginError(name, package, f"bad Config default: {exc}") from None
    return config


# ---------------------------------------------------------------- names, tables, configs


def policy_sections() -> tuple[str, ...]:
    """The scenario tables that hold the built-in policies' parameters."""
    return tuple(spec.section for spec in BUILTIN_CONFIGS.values() if spec.section)


def plugin_sections(tables: Iterable[str]) -> tuple[str, ...]:
    """Those of `tables` (top-level keys no built-in section knows) that name an installed plugin.

    The entry points are read only if `tables` is not empty; nothing is imported.
    """
    wanted = set(tables) - set(BUILTIN_CONFIGS)
    if not wanted:
        return ()
    return tuple(sorted({e.name for e in installed_plugins() if e.name in wanted}))


def policy_spec(name: str, flag: str | None = None) -> PolicyConfigSpec:
    """The config spec of policy `name`: a built-in's, or a plugin's (its `Config`, table `[name]`).

    Args:
        name: The policy name.
        flag: The flag or key the name came from, named in the error.

    Raises:
        ConfigError: an unknown policy; PluginError: a plugin that cannot be used.
    """
    spec = BUILTIN_CONFIGS.get(name)
    if spec is not None:
        return spec
    try:
        plugin = load_plugin(name)
    except PluginError as exc:
        raise PluginError(exc.plugin, exc.package, exc.problem, flag or "") from None
    except ConfigError as exc:
        raise ConfigError(f"{flag or 'policy'} {shown(name)}: {exc}") from None
    return PolicyConfigSpec(plugin.config, name, plugin.package)


def check_policy_name(name: str, flag: str = "--policy", *, scan: bool = True) -> str:
    """Return `name` if it is a built-in or an installed plugin that loads and checks out.

    Args:
        name: The policy name.
        flag: Named in the error (the flag or key it came from).
        scan: For a built-in name too, read the installed plugins and refuse one named like a
            built-in. The desktop commands do; a robot's entry point passes False, so that a
            built-in policy costs it no entry-point lookup (a plugin policy always does).

    Raises:
        ConfigError: an unknown policy, naming `flag` and the known names; PluginError: a plugin
            that cannot be used, naming it and its package.
    """
    policy_spec(name, flag)
    if scan and name in BUILTIN_CONFIGS:
        check_no_shadowing()
    return name


def policy_config(name: str, policy_params: Mapping[str, Mapping[str, Any]], where: Where | None = None) -> Any:
    """The typed config of policy `name` from a scenario's policy tables.

    Raises:
        ConfigError: an unknown policy, or a bad key or value in its table (named; a plugin's
            error also names its package).
    """
    spec = policy_spec(name)
    if spec.section is None:
        return spec.config()
    table = policy_params.get(spec.section, {})
    if spec.package is None:
        return check_config(spec.config, table, spec.section, where)
    base = where if where is not None else Where("<scenario>", "")
    if table and not config_fields(spec.config):
        expected = f"no keys: policy plugin {name!r} (package {spec.package}) has no parameters"
        raise base.child(name).child(sorted(table)[0]).error(expected)
    try:
        return check_config(spec.config, table, spec.section, base)
    except ConfigError as exc:
        raise ConfigError(f"{exc} (policy plugin {name!r}, package {spec.package})") from None


def validate_policy_tables(
    data: Mapping[str, Any], where: Where, plugins: Sequence[str] = ()
) -> dict[str, dict[str, Any]]:
    """Every policy table of parsed scenario `data`, each checked against its policy's config.

    Args:
        data: The parsed scenario.
        where: Its source, for error messages.
        plugins: The top-level tables of `data` that name installed plugins (`plugin_sections`).

    Returns:
        The raw tables by section name (the policies build their configs from them).

    Raises:
        ConfigError: a table that is not a table, or a bad key or value (named, with its line);
            a plugin's errors also name its package.
    """
    out: dict[str, dict[str, Any]] = {}
    names = [name for name, spec in BUILTIN_CONFIGS.items() if spec.section in data]
    for name in [*names, *plugins]:
        section = BUILTIN_CONFIGS[name].section if name in BUILTIN_CONFIGS else name
        assert section is not None
        if not isinstance(data[section], dict):
            raise where.child(section).error("a table", data[section])
        out[section] = dict(data[section])
        if name not in BUILTIN_CONFIGS:
            policy_spec(name, f"{where.source}: table '{name}'")  # a plugin that cannot be used, named as such
        policy_config(name, out, where)
    return out
