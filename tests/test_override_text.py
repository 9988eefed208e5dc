"""One override, one text: however a value is typed (`--set`, a mapping, a sweep's grid, an older
record), the run's record, its variant label and its digest say it one way (`override_text`), and a
scenario's float field takes `2` as `2.0` (`config.record._floats_where_taken`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import msgspec
import pytest

from pvfh_swarm.config.overrides import Override, override_text
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.config.scenario import scenario_values
from pvfh_swarm.orchestrator.log.format import run_digest


def record(overrides: Any) -> RunConfig:
    return RunConfig.from_scenario("sim2", seed=3, overrides=overrides)


@pytest.mark.parametrize(
    ("typings", "text"),
    [
        ((["walk.mu_m=2"], ["walk.mu_m = 2.0"], ["walk.mu_m=2.00"], {"walk.mu_m": 2}), "walk.mu_m=2.0"),
        ((["pvfh.scope=always"], ['pvfh.scope="always"'], {"pvfh.scope": "always"}), "pvfh.scope=always"),
        ((["pvfh.spread_deg=45"], ["pvfh.spread_deg=45.0"], ["pvfh.spread_deg=4.5e1"]), "pvfh.spread_deg=45.0"),
        ((["obstacles.0.x_m=7"], [" obstacles . 0 . x_m =7.0"]), "obstacles.0.x_m=7.0"),
    ],
)
def test_every_typing_of_one_value_is_one_record_one_label_and_one_digest(typings: tuple[Any, ...], text: str) -> None:
    configs = [record(t) for t in typings]
    assert {c.override_texts for c in configs} == {(text,)}
    assert len({c.to_msgpack() for c in configs}) == 1
    assert len({run_digest(c, "1.0") for c in configs}) == 1


def test_an_integer_field_keeps_its_integer_and_another_value_is_another_record() -> None:
    assert record(["max_steps=500"]).override_texts == ("max_steps=500",)
    assert [type(o.value) for o in record(["max_steps=500"]).overrides] == [int]
    assert run_digest(record(["walk.mu_m=2"]), "1.0") != run_digest(record(["walk.mu_m=2.5"]), "1.0")


def test_an_array_of_mixed_numbers_is_written_with_the_floats_its_field_holds() -> None:
    config = record(["start.positions=[[8, 2.5], [9, 2.5]]", "robots=2"])
    assert config.override_texts == ("start.positions=[[8.0, 2.5], [9.0, 2.5]]", "robots=2")


def test_a_record_that_kept_its_texts_as_typed_reads_and_hashes_as_the_written_form() -> None:
    """A record of an earlier version: `walk.mu_m = 2.5` as typed, the value 2.5."""
    written = record(["walk.mu_m=2.5"])
    typed = msgspec.structs.replace(written, overrides=(Override("walk.mu_m", 2.5, "walk.mu_m = 2.5"),))
    assert typed.to_msgpack() != written.to_msgpack()
    assert typed.override_texts == ("walk.mu_m=2.5",)
    assert run_digest(typed, "1.0") == run_digest(written, "1.0")


@pytest.mark.parametrize(
    "value",
    [
        "on_contact",
        "true",
        "inf",
        "a b",
        'say "hi"\nand\tgo\\',
        "del\x7fete",
        "2a",
        "ünïcode",
        2,
        -0.0,
        1e-05,
        float("inf"),
        True,
        [[8.0, 2.5], ["x", 1]],
        {"a": 1, "b c": "d", "e": {"f": [1.5]}},
    ],
)
def test_a_written_override_reads_back_as_its_value(value: Any) -> None:
    text = override_text("walk.k", value)
    back = Override.parse(text)
    assert back.text == text and back.key == "walk.k"
    assert msgspec.msgpack.encode(back.value) == msgspec.msgpack.encode(value)  # types too: 2 is not 2.0


def test_a_map_files_group_table_of_1_and_of_1_0_is_one_run_and_a_plugins_label_key_is_not_prose(
    tmp_path: Path,
) -> None:
    from pvfh_swarm.config.loader import shipped_path

    text = shipped_path("sec3").read_text(encoding="utf-8")
    groups = (
        '\n[[groups]]\nids = "0-1"\npolicy = "pvfh"\n[groups.walk]\nsigma_r_m = {}\n'
        '[[groups]]\nids = "2-6"\npolicy = "stress"\n'
    )
    digests = []
    for i, value in enumerate(("1", "1.0", "1.5")):
        path = tmp_path / f"g{i}.toml"
        path.write_text(text + groups.format(value), encoding="utf-8")
        digests.append(run_digest(RunConfig.from_scenario(str(path), seed=2), "1.0"))
    assert digests[0] == digests[1] != digests[2]
    a, b = (scenario_values(text + f'\n[myplugin]\nlabel = "{v}"\n') for v in ("model-a", "model-b"))
    assert a != b  # a plugin's `label` may change what it does: only an obstacle's is prose
    assert scenario_values(text) == scenario_values(text.replace('label = "U-trap"', 'label = "the trap"'))
