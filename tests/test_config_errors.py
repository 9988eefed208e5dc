"""Config errors name what the user gave: the override, not the shipped file; the obstacle's label."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from pvfh_swarm.config.fields import ConfigError, find_line
from pvfh_swarm.config.loader import load_scenario, parse_scenario, shipped_path, with_robots

LABELLED = """
name = "t"
robots = 2
max_steps = 10
measure = "coverage"

[start]
x_m = 10.0
y_m = 10.0
radius_m = 1.0

[[obstacles]]
kind = "circle"
label = "boulder"
x_m = 3.0
y_m = 3.0
radius_m = {radius}
"""


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        (["pvfh.sectors=0"], "override 'pvfh.sectors=0' (over "),
        (["walk.mu_m=2.0", "walk.sigma_r_m=-1"], "override 'walk.sigma_r_m=-1' (over "),
        (["obstacles.0.depth_m=-5"], "override 'obstacles.0.depth_m=-5' (over "),
        (["nosuch.key=1"], "override 'nosuch.key=1' (over "),
    ],
)
def test_a_bad_override_is_named_not_the_shipped_file(overrides: list[str], named: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_scenario("sim1", overrides)
    message = str(err.value)
    assert message.startswith(named), message
    assert not message.startswith(str(shipped_path("sim1")))


def test_an_error_in_the_file_itself_still_names_the_file_and_line_under_overrides() -> None:
    text = LABELLED.format(radius="-1.0")
    with pytest.raises(
        ConfigError, match=r"^t\.toml, line 17: field 'obstacles\[0\]\.radius_m' \(obstacle 'boulder'\)"
    ):
        parse_scenario(text, "t.toml", ["walk.sigma_r_m=2.0"])


@pytest.mark.parametrize(
    ("table", "key"),
    [("[start]", "radius_m"), ("[start]", '"radius_m"'), ("[start]", "'radius_m'"), ('[ "start" ]', '"radius_m"')],
)
def test_an_error_names_the_line_of_a_quoted_key_as_of_a_bare_one(table: str, key: str) -> None:
    # TOML reads "radius_m" and radius_m as one key: the error is at its line (10), not at the table's (7).
    text = LABELLED.format(radius="1.0").replace("[start]", table).replace("radius_m = 1.0", f"{key} = -2.0", 1)
    with pytest.raises(ConfigError, match=r"^t\.toml, line 10: field 'start\.radius_m': expected a number >= 0"):
        parse_scenario(text, "t.toml")


def test_obstacle_errors_name_the_label() -> None:
    with pytest.raises(ConfigError, match=r"obstacles\[0\]\.radius_m' \(obstacle 'boulder'\): expected a number > 0"):
        parse_scenario(LABELLED.format(radius="0.0"), "t.toml")
    # The start inside it: named by its label, in a file and through --robots alike.
    on_start = LABELLED.format(radius="0.5").replace("x_m = 3.0\ny_m = 3.0", "x_m = 11.0\ny_m = 10.0")
    with pytest.raises(ConfigError, match=r"it is inside obstacle 'boulder' \(obstacles\[0\]\)"):
        parse_scenario(on_start, "t.toml")
    # Robots on a circle of 1 m round (10, 10): 2 miss the boulder at (10, 11.2), the 4th of 4 is in it.
    two = parse_scenario(on_start.replace("x_m = 11.0\ny_m = 10.0", "x_m = 10.0\ny_m = 11.2"), "t.toml")
    with pytest.raises(ConfigError, match=r"robot 1's start .* inside obstacle 'boulder' \(obstacles\[0\]\)"):
        with_robots(two, 4)


def test_the_command_names_the_override(tmp_path: Path) -> None:
    argv = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--inproc", "--out", str(tmp_path / "out")]
    done = subprocess.run([*argv, "--set", "pvfh.sectors=0"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.startswith("error: override 'pvfh.sectors=0' (over "), done.stderr
    assert "field 'pvfh.sectors': expected a number >= 1" in done.stderr
    assert not (tmp_path / "out").exists()


POLYGON = """
name = "t"
robots = 2
max_steps = 10
measure = "coverage"

[[obstacles]]
kind = "polygon"
points = [
    [3.0, 3.0],  # a corner: [x, y] # not a table
    [5.0, 3.0],
    [4.0, "]"],
    [4.0, 5.0]
]
label = {label}
"""


def test_an_error_after_a_multi_line_array_names_its_own_line_not_the_tables() -> None:
    # The array's lines start with "[" as a table header does; the key after it is at line 15, not 7.
    with pytest.raises(ConfigError, match=r"^t\.toml, line 15: field 'obstacles\[0\]\.label': expected a string"):
        parse_scenario(POLYGON.format(label="7"), "t.toml")


@pytest.mark.parametrize(
    "between",
    [
        'points = [\n  [3.0, 3.0],  # [x, y]\n  [4.0, "]"],\n  [5.0, 3.0]\n]',  # an array over lines
        "# points = [\n#   [3.0, 3.0],\n# ]",  # an array commented out
        '"x=[" = 1',  # a quoted key holding "=" and "["
        'notes = """\nratio = [approx\n[not a table]\n"""',  # a multi-line string
        'tags = ["a\\"b", "[x"]',  # an escaped quote
        "grid = { a = [\n  1,\n  2 ] }",  # an inline table's array over lines
    ],
)
def test_find_line_finds_a_key_after_lines_that_only_look_like_headers_or_keys(between: str) -> None:
    text = f'[world]\nkind = "polygon"\n{between}\nsize = "bad"\n\n[next]\nsize = 1\n'
    assert find_line(text, ["world", "size"]) == text.splitlines().index('size = "bad"') + 1
