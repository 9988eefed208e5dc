"""Scenario files: every shipped map loads; every bad file is refused, naming the field and line."""

from __future__ import annotations

from pathlib import Path

import pytest

from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.loader import SHIPPED, load_scenario, parse_scenario, shipped_path, with_robots
from pvfh_swarm.config.scenario import Circle, Polygon, point_in_obstacle

GOOD = """
name = "t"
robots = 2
max_steps = 10
measure = "coverage"

[start]
x_m = 10.0
y_m = 10.0
radius_m = 1.0

[walk]
sigma_r_m = 3.0

[[obstacles]]
kind = "circle"
x_m = 3.0
y_m = 3.0
radius_m = 1.0

[[obstacles]]
kind = "polygon"
points = [[15.0, 15.0], [17.0, 15.0], [16.0, 17.0]]
"""


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_and_say_which_figure(name: str) -> None:
    s = load_scenario(name)
    assert s.name == name
    head = shipped_path(name).read_text().splitlines()[0]
    assert head.startswith("#") and "Fig" in head
    for x, y in s.start.place(s.robots):
        assert not any(point_in_obstacle(x, y, ob) for ob in s.obstacles)


def test_paper_robot_counts_and_caps() -> None:
    assert (load_scenario("sec3").robots, load_scenario("sec3").max_steps) == (7, 100)
    assert (load_scenario("sim1").robots, load_scenario("sim1").max_steps) == (1, 200)
    assert (load_scenario("sim2").robots, load_scenario("sim2").max_steps) == (10, 400)


def test_good_file_parses_to_typed_config() -> None:
    s = parse_scenario(GOOD, "good.toml")
    assert s.walk.sigma_r_m == 3.0 and s.walk.step_sigma_m == 1.0
    assert isinstance(s.obstacles[0], Circle) and isinstance(s.obstacles[1], Polygon)
    assert s.field.stop_margin_m == 0.05 and s.coverage.cell_m == 0.25


@pytest.mark.parametrize(
    ("change", "field", "line"),
    [
        (("sigma_r_m = 3.0", 'sigma_r_m = "wide"'), "walk.sigma_r_m", 13),
        (("sigma_r_m = 3.0", "sigma_r_m = -1.0"), "walk.sigma_r_m", 13),
        (("sigma_r_m = 3.0", "sigma_r = 3.0"), "walk.sigma_r", 13),
        (("robots = 2", "robots = 2.5"), "robots", 3),
        (('measure = "coverage"', 'measure = "speed"'), "measure", 5),
        (('kind = "circle"', 'kind = "blob"'), "obstacles[0].kind", 16),
        (("radius_m = 1.0\n\n[[obstacles]]", "radius_m = 0.0\n\n[[obstacles]]"), "obstacles[0].radius_m", 19),
        (("[[15.0, 15.0], [17.0, 15.0], [16.0, 17.0]]", "[[15.0, 15.0], [17.0, 15.0]]"), "obstacles[1].points", 23),
        (("[16.0, 17.0]]", "[16.0, nan]]"), "obstacles[1].points[2][1]", 23),
    ],
)
def test_bad_values_name_file_field_and_line(change: tuple[str, str], field: str, line: int) -> None:
    text = GOOD.replace(*change)
    assert text != GOOD
    with pytest.raises(ConfigError) as info:
        parse_scenario(text, "mine.toml")
    msg = str(info.value)
    assert "mine.toml" in msg and f"'{field}'" in msg and f"line {line}" in msg, msg
    assert "expected" in msg


def test_missing_key_and_unknown_section() -> None:
    with pytest.raises(ConfigError, match=r"'max_steps'.*present"):
        parse_scenario(GOOD.replace("max_steps = 10\n", ""), "m.toml")
    with pytest.raises(ConfigError, match="'wlak'"):
        parse_scenario(GOOD + "\n[wlak]\nx = 1\n", "m.toml")


def test_syntax_error_names_file_and_line() -> None:
    with pytest.raises(ConfigError, match=r"m\.toml: not valid TOML.*line 3"):
        parse_scenario('name = "t"\nrobots = 2\nmax_steps = = 3\n', "m.toml")


def test_start_inside_an_obstacle_is_refused() -> None:
    text = GOOD.replace("x_m = 3.0\ny_m = 3.0", "x_m = 10.0\ny_m = 10.0\n").replace(
        "radius_m = 1.0\n\n[[", "radius_m = 3.0\n\n[["
    )
    with pytest.raises(ConfigError, match="inside obstacles\\[0\\]"):
        parse_scenario(text, "m.toml")


def test_start_outside_the_field_is_refused() -> None:
    with pytest.raises(ConfigError, match="inside the field"):
        parse_scenario(GOOD.replace("[start]\nx_m = 10.0", "[start]\nx_m = 25.0"), "m.toml")


def test_overrides_apply_and_are_validated() -> None:
    s = parse_scenario(GOOD, "m.toml", ["walk.sigma_r_m=5.5", "pvfh.scope=on_contact"])
    assert s.walk.sigma_r_m == 5.5 and s.policy_params["pvfh"]["scope"] == "on_contact"
    with pytest.raises(ConfigError, match=r"section\.key=value"):
        parse_scenario(GOOD, "m.toml", ["walk.sigma_r_m"])
    with pytest.raises(ConfigError, match=r"walk\.sigma_r_m"):
        parse_scenario(GOOD, "m.toml", ["walk.sigma_r_m=-2"])


def test_robot_count_override() -> None:
    s = with_robots(load_scenario("sim2"), 50)
    assert s.robots == 50 and len(s.start.place(50)) == 50
    with pytest.raises(ConfigError, match="positions"):
        with_robots(load_scenario("sim1"), 3)


def test_missing_file_and_user_path(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(tmp_path / "nope.toml")
    p = tmp_path / "mine.toml"
    p.write_text(GOOD)
    assert load_scenario(p).name == "t"
