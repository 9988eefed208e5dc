"""A spec's size is known before any job is built, and refused above the limit; job names never collide."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pvfh_swarm.experiments.jobs import spec_jobs
from pvfh_swarm.experiments.spec import DEFAULT_MAX_JOBS, SpecError, check_job_count, job_count, parse_spec

BASE = """
name = "big"
runs = {runs}
scenarios = ["sim1"]
policies = ["pvfh"]
inproc = true
"""


def _grid(*sizes: int) -> str:
    keys = ("walk.sigma_r_m", "pvfh.spread_deg", "walk.mu_m")
    lines = [f'"{k}" = [{", ".join(f"{1.0 + i / n}" for i in range(n))}]' for k, n in zip(keys, sizes, strict=False)]
    return "[grid]\n" + "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    ("text", "count", "product"),
    [
        (BASE.format(runs=1_000_000_000), 1_000_000_000, "1 grid point x 1 policy x 1,000,000,000 seeds"),
        (BASE.format(runs=1) + _grid(1000, 1000), 1_000_000, "1,000,000 grid points (1,000 x 1,000)"),
        (BASE.format(runs=10) + _grid(1000, 1000, 1000), 10**10, "1,000,000,000 grid points (1,000 x 1,000 x 1,000)"),
    ],
)
def test_a_spec_too_large_is_refused_naming_the_product_before_any_job_exists(
    tmp_path: Path, text: str, count: int, product: str
) -> None:
    spec = parse_spec(text, "big.toml")  # the grid's product is not built by parsing
    assert job_count(spec) == count
    with pytest.raises(SpecError, match=rf"{count:,} jobs .*{re.escape(product)}.*over the limit of 100,000"):
        spec_jobs(spec)
    assert check_job_count(spec, max_jobs=count) == count
    # The command: exit 2, one line, nothing created. Before the count was checked, this built the
    # job list (memory growing by GBs a minute, no output): the timeout bounds it, it times nothing.
    path = tmp_path / "big.toml"
    path.write_text(text)
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "pvfh_swarm.experiments.cli", "sweep", str(path), "--out", str(out)]
    for extra in ([], ["--dry-run"]):
        done = subprocess.run([*argv, *extra], capture_output=True, text=True, timeout=60, cwd=tmp_path)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1, done.stderr[-2000:]
        assert lines[0].startswith("error: spec ") and product in lines[0] and "--max-jobs" in lines[0]
        assert not out.exists() and done.stdout == ""


def test_the_limit_counts_the_runs_and_parts_asked_for() -> None:
    text = BASE.format(runs=10) + _grid(100, 100)  # 100,000 jobs: at the limit
    spec = parse_spec(text, "s.toml")
    assert check_job_count(spec) == DEFAULT_MAX_JOBS
    with pytest.raises(SpecError, match="110,000 jobs"):
        check_job_count(spec, runs=11)
    assert check_job_count(spec, runs=1) == 10_000


def test_max_jobs_raises_the_limit_on_the_command_line(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(BASE.format(runs=3) + _grid(2, 2))  # 12 jobs
    argv = [sys.executable, "-m", "pvfh_swarm.experiments.cli", "sweep", str(path), "--dry-run"]
    refused = subprocess.run([*argv, "--max-jobs", "11"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert refused.returncode == 2 and "12 jobs" in refused.stderr and "limit of 11 jobs" in refused.stderr
    listed = subprocess.run([*argv, "--max-jobs", "12"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert listed.returncode == 0, listed.stderr[-2000:]
    assert len(listed.stdout.splitlines()) == 12


values = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(-(10**6), 10**6),
    st.text(st.characters(exclude_categories=("Cs",)), min_size=1, max_size=8),
    st.booleans(),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(values, min_size=2, max_size=6))
def test_job_names_are_unique_for_any_grid_values(grid: list[object]) -> None:
    """Signs, exponents, strings that differ only in punctuation: every grid value its own log."""
    distinct = list(dict.fromkeys(grid))  # what the spec calls the same value (1 == 1.0 == true) is listed twice
    if len(distinct) < 2:
        return
    toml_values = ", ".join(_toml(v) for v in distinct)
    spec = parse_spec(BASE.format(runs=1) + f'[grid]\n"obstacles.0.x_m" = [{toml_values}]\n', "s.toml")
    names = [j.name for j in spec_jobs(spec)]
    assert len(set(names)) == len(names) == len(distinct), names
    assert all("/" not in n and n.isprintable() for n in names)


def test_signed_values_make_different_names_and_plain_ones_keep_theirs() -> None:
    spec = parse_spec(BASE.format(runs=1) + '[grid]\n"obstacles.0.x_m" = [-1.0, 1.0, 2.5e-7]\n', "s.toml")
    names = [j.name for j in spec_jobs(spec)]
    assert len(set(names)) == 3
    assert names[1] == "sim1-pvfh-obstacles.0.x_m_1.0-s1"  # a plain value's name is what it always was
    assert names[0].startswith("sim1-pvfh-obstacles.0.x_m_1.0_") and names[0] != names[1]


def _toml(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + "".join(c if _plain(c) else f"\\U{ord(c):08x}" for c in value) + '"'
    return repr(value)


def _plain(c: str) -> bool:
    return (c.isascii() and c.isalnum()) or c in " -_.,;:!?"
