"""Config classes of both kinds: the built-ins' msgspec Structs and a plugin's frozen dataclass, read alike."""

from __future__ import annotations

import re
from dataclasses import FrozenInstanceError, dataclass

import pytest

from pvfh_swarm.config.fields import ConfigError, Where, config_fields, from_table, replace_config
from pvfh_swarm.config.policies import PvfhConfig
from pvfh_swarm.config.scenario import UShape, Waypoint


@dataclass(frozen=True, slots=True)
class PluginConfig:
    """A plugin's Config as docs/PLUGINS.md shows one (here with a required field, for the test)."""

    gap_m: float
    turns: int = 3


def test_fields_and_their_defaults_are_read_from_either_kind() -> None:
    assert config_fields(Waypoint) == [("step", False), ("x_m", False), ("y_m", False)]
    assert config_fields(UShape) == [
        ("x_m", False),
        ("y_m", False),
        ("width_m", False),
        ("depth_m", False),
        ("thickness_m", False),
        ("opening_deg", True),
        ("anchor", True),
    ]
    assert all(has_default for _, has_default in config_fields(PvfhConfig))
    assert config_fields(PluginConfig) == [("gap_m", False), ("turns", True)]


def test_a_missing_required_key_is_named_for_either_kind() -> None:
    with pytest.raises(ConfigError, match=re.escape("field 'waypoint.x_m': expected this key to be present")):
        from_table(Waypoint, {"step": 3, "y_m": 1.0}, Where("t.toml", "").child("waypoint"))
    with pytest.raises(ConfigError, match=re.escape("field 'mine.gap_m': expected this key to be present")):
        from_table(PluginConfig, {"turns": 2}, Where("t.toml", "").child("mine"))
    assert from_table(UShape, {"x_m": 1, "y_m": 2, "width_m": 3, "depth_m": 2, "thickness_m": 0.5}, Where("t", ""))
    assert from_table(PluginConfig, {"gap_m": 0.5}, Where("t", "")) == PluginConfig(0.5)


def test_a_config_class_s_hints_are_evaluated_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every brain of a swarm builds its policy's config: the class's string annotations are read once."""
    import typing

    @dataclass(frozen=True)
    class Fresh:  # a class no earlier test has built
        gap_m: float
        turns: int = 1

    real, calls = typing.get_type_hints, []
    monkeypatch.setattr(typing, "get_type_hints", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    built = [from_table(Fresh, {"gap_m": 0.5, "turns": t}, Where("t", "")) for t in (1, 2, 3)]
    assert built == [Fresh(0.5, 1), Fresh(0.5, 2), Fresh(0.5, 3)]
    assert calls == [Fresh]


def test_a_copy_with_changes_for_either_kind_leaves_the_original() -> None:
    pvfh = PvfhConfig()
    changed = replace_config(pvfh, sectors=12)
    assert (changed.sectors, pvfh.sectors, changed.kernel) == (12, 36, pvfh.kernel)
    assert type(changed) is PvfhConfig
    plugin = PluginConfig(0.5)
    assert replace_config(plugin, turns=9) == PluginConfig(0.5, 9) and plugin.turns == 3
    with pytest.raises(TypeError):
        replace_config(pvfh, no_such_field=1)


def test_both_kinds_are_frozen_and_compare_by_value() -> None:
    with pytest.raises(AttributeError):
        PvfhConfig().sectors = 3  # type: ignore[misc]
    with pytest.raises(FrozenInstanceError):
        PluginConfig(0.5).turns = 1  # type: ignore[misc]
    assert PvfhConfig() == PvfhConfig() and hash(PvfhConfig()) == hash(PvfhConfig())
    assert PvfhConfig(sectors=12) != PvfhConfig()
