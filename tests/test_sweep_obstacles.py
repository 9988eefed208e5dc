"""The `u` obstacle kind and overrides that address an obstacle by index (`obstacles.0.depth_m`)."""

from __future__ import annotations

import math
import re

import pytest

from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.loader import load_scenario, parse_scenario
from pvfh_swarm.config.scenario import Polygon, UShape, point_in_obstacle, polygon_area2, self_intersection

TODAYS_U = (
    (6.0, 7.0),
    (6.5, 7.0),
    (6.5, 12.0),
    (13.5, 12.0),
    (13.5, 7.0),
    (14.0, 7.0),
    (14.0, 12.5),
    (6.0, 12.5),
)
"""The U of sim1 and sec3 as the polygon both files listed before the `u` kind existed."""

BASE = """
name = "t"
robots = 1
max_steps = 10
measure = "goal"
[start]
positions = [[10.0, 2.5]]
[[obstacles]]
kind = "u"
x_m = 10.0
y_m = 7.0
width_m = 8.0
depth_m = 5.5
thickness_m = 0.5
"""


@pytest.mark.parametrize("name", ["sim1", "sec3"])
def test_the_shipped_u_is_todays_polygon_bit_for_bit(name: str) -> None:
    (u,) = load_scenario(name).obstacles
    assert isinstance(u, Polygon)
    assert [(x.hex(), y.hex()) for x, y in u.points] == [(x.hex(), y.hex()) for x, y in TODAYS_U]


@pytest.mark.parametrize("opening_deg", [0.0, 90.0, 180.0, 270.0, 30.0])
@pytest.mark.parametrize("anchor", ["opening", "centre"])
def test_a_u_is_a_simple_polygon_open_where_it_says(opening_deg: float, anchor: str) -> None:
    w, d, t = 6.0, 4.0, 0.5
    u = UShape(10.0, 10.0, w, d, t, opening_deg, anchor)  # type: ignore[arg-type]
    poly = u.polygon()
    assert self_intersection(poly.points) is None
    assert abs(polygon_area2(poly.points)) / 2 == pytest.approx(w * d - (w - 2 * t) * (d - t))
    fx, fy = math.cos(math.radians(opening_deg)), math.sin(math.radians(opening_deg))
    mouth = (10.0, 10.0) if anchor == "opening" else (10.0 + fx * d / 2, 10.0 + fy * d / 2)
    inward = (-fx, -fy)
    side = (-fy, fx)

    def at(along: float, across: float) -> tuple[float, float]:
        return (mouth[0] + along * inward[0] + across * side[0], mouth[1] + along * inward[1] + across * side[1])

    assert not point_in_obstacle(*at(-0.1, 0.0), poly)  # just outside the opening
    assert not point_in_obstacle(*at(d / 2, 0.0), poly)  # the pocket is free
    assert point_in_obstacle(*at(d - t / 2, 0.0), poly)  # the closed end
    assert point_in_obstacle(*at(d / 2, w / 2 - t / 2), poly)  # the right arm
    assert point_in_obstacle(*at(d / 2, -w / 2 + t / 2), poly)  # the left arm
    assert not point_in_obstacle(*at(d + 0.1, 0.0), poly)  # beyond the closed end


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("width_m = 8.0", "width_m = 1.0", "obstacles[0].width_m"),
        ("depth_m = 5.5", "depth_m = 0.5", "obstacles[0].depth_m"),
        ("thickness_m = 0.5", "thickness_m = 0.0", "obstacles[0].thickness_m"),
        ("thickness_m = 0.5", "thickness_m = 0.5\nopening_deg = 360.0", "obstacles[0].opening_deg"),
        ("thickness_m = 0.5", "thickness_m = 0.5\nanchor = 'middle'", "obstacles[0].anchor"),
        ("thickness_m = 0.5", "thickness_m = 0.5\nradius_m = 1.0", "obstacles[0].radius_m"),
        ("width_m = 8.0\n", "", "obstacles[0].width_m"),
        ('kind = "u"', 'kind = "circle"\nradius_m = 1.0', "obstacles[0].depth_m"),
    ],
)
def test_a_bad_u_is_refused_naming_its_field(old: str, new: str, field: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(f"field '{field}'")):
        parse_scenario(BASE.replace(old, new), "u.toml")


def test_an_override_addresses_an_obstacle_by_index() -> None:
    s = parse_scenario(BASE, "u.toml", ["obstacles.0.depth_m=3.0", "obstacles.0.opening_deg=90.0"])
    (poly,) = s.obstacles
    assert isinstance(poly, Polygon)
    assert poly.points == UShape(10.0, 7.0, 8.0, 3.0, 0.5, 90.0).polygon().points
    shipped = load_scenario("sim1", ["obstacles.0.width_m=4.0"])
    assert isinstance(shipped.obstacles[0], Polygon) and shipped.obstacles[0].points[0] == (8.0, 7.0)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("obstacles.1.depth_m=3.0", "'obstacles' is an array of 1 entries; expected an index below 1"),
        ("obstacles.first.depth_m=3.0", "'obstacles' is an array of 1 entries"),
        ("obstacles.depth_m=3.0", "'obstacles' is an array of 1 entries"),
        ("obstacles.0.points=[[1.0, 1.0]]", r"field 'obstacles\[0\]\.points'"),
    ],
)
def test_a_bad_indexed_override_is_refused(override: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_scenario(BASE, "u.toml", [override])


def test_a_u_that_swallows_the_start_is_refused() -> None:
    with pytest.raises(ConfigError, match="inside obstacles\\[0\\]"):
        parse_scenario(BASE, "u.toml", ["obstacles.0.x_m=13.75", "obstacles.0.y_m=0.5"])  # the left arm


def test_an_obstacle_without_a_required_key_is_refused_naming_it() -> None:
    circle = BASE.split("[[obstacles]]")[0] + '[[obstacles]]\nkind = "circle"\nx_m = 3.0\ny_m = 3.0\n'
    with pytest.raises(ConfigError, match=re.escape("field 'obstacles[0].radius_m': expected this key to be present")):
        parse_scenario(circle, "c.toml")
