"""`keys.ascii_int`: the one reading of a user's or a key's digits, and the key layout's robot ids."""

from __future__ import annotations

import pytest

from pvfh_swarm.protocol import keys


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("0", 0),
        ("7", 7),
        ("007", 7),  # a user's leading zeros are harmless; a key's are not (below)
        ("9" * keys.MAX_DIGITS, int("9" * keys.MAX_DIGITS)),
        ("9" * (keys.MAX_DIGITS + 1), None),  # int() raises ValueError past its limit
        ("", None),
        ("\u00b2", None),  # str.isdigit takes it, int() refuses it
        ("\u0663", None),  # Arabic-Indic 3: int() takes it, no key or flag of ours spells it
        ("+7", None),
        ("-7", None),
        (" 7", None),
        ("7 ", None),
        ("7_0", None),
        ("0x7", None),
    ],
)
def test_ascii_int_reads_ascii_digits_only(text: str, value: int | None) -> None:
    assert keys.ascii_int(text) == value


@pytest.mark.parametrize("robot", ["00", "007", "\u00b2", "\u0663", "9" * 5000, "+1", ""])
def test_a_key_names_a_robot_only_as_the_layout_spells_it(robot: str) -> None:
    pose = keys.pose("r", 7).replace("/7/", f"/{robot}/")
    token = keys.alive_robot("r", 7).replace("/7", f"/{robot}")
    assert keys.parse(pose) is None and keys.robot_of(pose) is None
    assert keys.parse(token) is None and keys.robot_of(token) is None


def test_every_robot_key_the_layout_builds_parses_back_to_its_robot() -> None:
    for robot in (0, 1, 9, 10, 4095):
        for key in (keys.pose("r", robot), keys.contact("r", robot), keys.robot_event("r", robot)):
            parsed = keys.parse(key)
            assert parsed is not None and parsed.robot == robot and keys.robot_of(key) == robot
        alive = keys.parse(keys.alive_robot("r", robot))
        assert alive is not None and alive.kind is keys.Kind.ALIVE and alive.robot == robot
