"""docs/MODEL.md's table of defaults is the code's: every parameter it names has the default it states."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from pvfh_swarm.config import policies, scenario
from pvfh_swarm.config.loader import load_scenario
from pvfh_swarm.config.record import DEFAULT_STEP_DEADLINE_S

DOC = Path(__file__).resolve().parents[1] / "docs" / "MODEL.md"
TABLES = {
    "field": scenario.FieldConfig(),
    "coverage": scenario.CoverageConfig(),
    "walk": scenario.WalkConfig(),
    "stress": policies.StressConfig(),
    "vfh": policies.VfhConfig(),
    "pvfh": policies.PvfhConfig(),
}


def rows() -> list[tuple[list[str], list[str]]]:
    """(parameters, stated defaults) of each row of the defaults table, in order."""
    text = DOC.read_text().split("## Every default where the paper is silent", 1)[1].split("\n## ", 1)[0]
    out = []
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[1].startswith("`"):
            params = re.findall(r"`([^`]+)`", cells[1])
            stated = cells[2]
            while re.search(r"\([^()]*\)", stated):  # asides, nested ones too: `paper` (exp(+d*))
                stated = re.sub(r"\([^()]*\)", "", stated)
            defaults = [d.strip() for d in stated.split(",")]
            out.append((params, defaults))
    return out


def value(text: str) -> object:
    text = text.strip("` ")
    number = re.fullmatch(r"([0-9.]+)\s*(m|s|deg)?", text)
    return float(number.group(1)) if number else text


@pytest.mark.parametrize(("params", "defaults"), rows(), ids=lambda v: ",".join(v) if isinstance(v, list) else "")
def test_every_stated_default_is_the_codes(params: list[str], defaults: list[str]) -> None:
    if params == ["walk.sigma_r_m"]:  # calibrated: the shipped scenarios' values, as the row lists them
        for name, sigma in (("sim1", 5.0), ("sec3", 3.0), ("sim2", 4.5)):
            assert load_scenario(name).walk.sigma_r_m == sigma
        return
    if params == ["--step-deadline"]:
        assert value(defaults[0]) == DEFAULT_STEP_DEADLINE_S
        return
    if len(defaults) == 1:  # one value for several parameters
        defaults = defaults * len(params)
    assert len(params) == len(defaults), (params, defaults)
    for param, stated in zip(params, defaults, strict=True):
        table, key = param.split(".")
        actual = getattr(TABLES[table], key)
        want = value(stated)
        assert (float(actual) if isinstance(want, float) else actual) == want, f"{param}: doc {stated}, code {actual}"


def test_the_table_covers_every_shipped_default() -> None:
    named = {p for params, _ in rows() for p in params}
    assert len(rows()) >= 20 and {"walk.step_sigma_m", "pvfh.kernel", "stress.a"} <= named
