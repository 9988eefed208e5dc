"""Sweep specs: the format, its errors (exit 2 naming the key, before any folder exists), grid values."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from pvfh_swarm.config.overrides import apply_override, override_text
from pvfh_swarm.experiments.cli import app
from pvfh_swarm.experiments.jobs import Job, check_jobs, grid_columns, grid_values, spec_jobs
from pvfh_swarm.experiments.spec import SpecError, load_spec, parse_spec

ISSUE_EXAMPLE = """
name = "trap-depth"
runs = 2
scenarios = ["sim1", "maps/my_map.toml"]
policies = ["backstep", "pvfh"]
robots = [1]
max_steps = 30
inproc = true
[grid]
"obstacles.0.depth_m" = [3.0, 5.0]
"pvfh.spread_deg" = [0.0, 45.0]
"""


def test_the_issue_example_parses_into_its_cells_in_order(tmp_path: Path) -> None:
    spec = parse_spec(ISSUE_EXAMPLE, "s.toml", tmp_path)
    (part,) = spec.parts
    assert part.name == "trap-depth" and part.robots == (1,) and part.max_steps == 30
    assert part.scenarios == ("sim1", str((tmp_path / "maps" / "my_map.toml").resolve()))
    assert part.points == (
        (("obstacles.0.depth_m", 3.0), ("pvfh.spread_deg", 0.0)),
        (("obstacles.0.depth_m", 3.0), ("pvfh.spread_deg", 45.0)),
        (("obstacles.0.depth_m", 5.0), ("pvfh.spread_deg", 0.0)),
        (("obstacles.0.depth_m", 5.0), ("pvfh.spread_deg", 45.0)),
    )
    jobs = spec_jobs(spec)
    assert len(jobs) == 2 * 4 * 2 * 2
    first = jobs[0]
    assert first == Job("trap-depth", "sim1", "backstep", 1, ("obstacles.0.depth_m=3.0", "pvfh.spread_deg=0.0"), 30, 1)
    assert first.name == "sim1-backstep-obstacles.0.depth_m_3.0-pvfh.spread_deg_0.0-r1-cap30-s1"
    assert [j.policy for j in jobs[:4]] == ["backstep", "backstep", "pvfh", "pvfh"]
    assert jobs[16].name.startswith("my_map-backstep-")


@pytest.mark.parametrize(
    ("edit", "named"),
    [
        (("runs = 2", "runs = 2\nseeds = 3"), "seeds: unknown key"),
        (("runs = 2", "runs = 0"), "runs: expected an integer >= 1"),
        (("runs = 2", "runs = 1" + "0" * 5000), "not valid TOML: an integer of more than"),  # int()'s ValueError
        (('policies = ["backstep", "pvfh"]', "policies = []"), "policies: expected a non-empty list"),
        (('policies = ["backstep", "pvfh"]', 'policies = ["pvfh", "pvfh"]'), "policies: 'pvfh' is listed twice"),
        (('policies = ["backstep", "pvfh"]', 'policies = ["pvfh", "greedy"]'), "policies[1]: "),
        (("[3.0, 5.0]", "[]"), "grid.'obstacles.0.depth_m': expected a non-empty list"),
        (('"pvfh.spread_deg"', '"spread"'), "'spread' is not a scenario parameter"),
        (("robots = [1]", "robots = [0]"), "robots[0]: expected an integer >= 1"),
        (("inproc = true", "inproc = 1"), "inproc: expected true or false"),
        (("[grid]", 'points = [{ "pvfh.scope" = "always" }]\n[grid]'), "points: give either grid or points"),
        (('name = "trap-depth"', 'name = "a b"'), "name: expected a name"),
        (("[3.0, 5.0]", "[" + "[" * 300 + "]" * 300 + "]"), "not valid TOML: values nested more than 32 deep"),
        (("[3.0, 5.0]", "[" + "[" * 600 + "]" * 600 + "]"), "not valid TOML: values nested more than 32 deep"),
    ],
)
def test_a_bad_spec_is_refused_naming_the_key(edit: tuple[str, str], named: str) -> None:
    text = ISSUE_EXAMPLE.replace(*edit)
    assert text != ISSUE_EXAMPLE
    with pytest.raises(SpecError) as err:
        parse_spec(text, "s.toml")
    assert named in str(err.value) and str(err.value).startswith("spec s.toml: ")


def test_parts_take_the_top_level_keys_as_defaults() -> None:
    spec = parse_spec(
        """
        name = "p"
        runs = 1
        scenarios = ["sim1"]
        policies = ["stress"]
        grid = { "walk.sigma_r_m" = [4.0] }
        [[parts]]
        name = "a"
        [[parts]]
        name = "b"
        policies = ["pvfh"]
        points = [{ "pvfh.scope" = "on_contact" }, { "pvfh.kernel" = "decay", "pvfh.scope" = "always" }]
        [report]
        phase_map = ["walk.sigma_r_m", "pvfh.scope"]
        reference = "pvfh"
        """
    )
    a, b = spec.parts
    assert (a.name, a.policies, a.points) == ("a", ("stress",), ((("walk.sigma_r_m", 4.0),),))
    assert b.points == ((("pvfh.scope", "on_contact"),), (("pvfh.kernel", "decay"), ("pvfh.scope", "always")))
    assert spec.keys == ("walk.sigma_r_m", "pvfh.scope", "pvfh.kernel")
    with pytest.raises(SpecError, match=r"report.phase_map: 'walk.mu_m' is not a grid key"):
        parse_spec(ISSUE_EXAMPLE + '[report]\nphase_map = ["walk.mu_m", "pvfh.spread_deg"]\n')
    with pytest.raises(SpecError, match=r"report.reference: 'vfh' is not a policy of this spec"):
        parse_spec(ISSUE_EXAMPLE + '[report]\nreference = "vfh"\n')


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (4.0, "4.0"),
        (5, "5"),
        (1e-05, "1e-05"),
        (True, "true"),
        ("on_contact", "on_contact"),
        ("true", '"true"'),
        ("a b", '"a b"'),
        ('say "hi"', '"say \\"hi\\""'),
        ((1.0, "x"), '[1.0, "x"]'),
    ],
)
def test_a_grid_value_becomes_an_override_that_reads_back_as_itself(value: object, text: str) -> None:
    item = override_text("walk.k", value)  # type: ignore[arg-type]
    assert item == f"walk.k={text}"
    data: dict[str, object] = {}
    apply_override(data, item)
    expected = list(value) if isinstance(value, tuple) else value
    assert data == {"walk": {"k": expected}}


def test_a_grid_key_that_is_not_a_parameter_of_every_scenario_is_named() -> None:
    spec = parse_spec(ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', ', "sim2"'), "s.toml")
    with pytest.raises(SpecError) as err:
        check_jobs(spec, spec_jobs(spec))
    message = str(err.value)
    assert "grid key 'obstacles.0.depth_m' = 3.0 is not a valid parameter of scenario 'sim2'" in message
    assert "obstacles[0].depth_m" in message and "\n" not in message
    typo = parse_spec(ISSUE_EXAMPLE.replace('"pvfh.spread_deg"', '"pvfh.spread"'), "s.toml")
    with pytest.raises(SpecError, match=r"grid key 'pvfh.spread' = 0.0 is not a valid parameter of scenario 'sim1'"):
        check_jobs(typo, spec_jobs(typo))
    missing = parse_spec(ISSUE_EXAMPLE, "s.toml")
    with pytest.raises(SpecError, match=r"my_map\.toml"):
        check_jobs(missing, spec_jobs(missing))


def test_a_grid_point_that_breaks_the_scenario_is_named() -> None:
    spec = parse_spec(ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', "").replace("[3.0, 5.0]", "[3.0, 0.4]"), "s.toml")
    with pytest.raises(SpecError, match=r"grid key 'obstacles.0.depth_m' = 0.4 .*more than thickness_m"):
        check_jobs(spec, spec_jobs(spec))


@pytest.mark.parametrize("index", ["\u00b2", "9" * 5000])
def test_a_grid_key_index_int_cannot_read_is_no_value_not_a_crash(index: str) -> None:
    """'²' is a digit to str.isdigit and not to int(), 5,000 digits more than int() reads: the key
    holds nothing, as any other key the file lacks."""
    base = Job("p", "sim1", "pvfh", 1)
    assert grid_values(base, (f"obstacles.{index}.depth_m", "obstacles.0.depth_m")) == {
        f"obstacles.{index}.depth_m": None,
        "obstacles.0.depth_m": 5.5,
    }


def test_grid_columns_hold_the_grid_value_or_the_scenario_files() -> None:
    base = Job("p", "sim1", "pvfh", 1)
    deep = Job("p", "sim1", "pvfh", 1, ("obstacles.0.depth_m=7.0", "pvfh.scope=on_contact"))
    keys = ("obstacles.0.depth_m", "walk.sigma_r_m", "pvfh.scope")
    assert grid_values(base, keys) == {"obstacles.0.depth_m": 5.5, "walk.sigma_r_m": 5.0, "pvfh.scope": None}
    assert grid_columns([base, deep], keys) == {
        "obstacles.0.depth_m": [5.5, 7.0],
        "walk.sigma_r_m": [5.0, 5.0],
        "pvfh.scope": [None, "on_contact"],
    }


@pytest.mark.parametrize(
    ("spec_text", "args", "named"),
    [
        (ISSUE_EXAMPLE.replace("runs = 2", "runs = 2\nseedz = 1"), [], "seedz: unknown key"),
        (ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', ', "sim2"'), [], "grid key 'obstacles.0.depth_m'"),
        (ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', ""), ["--shard", "3/2"], "--shard '3/2'"),
        (ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', ""), ["--shard", "1/" + "2" * 5000], "--shard '1/222"),  # int()
        (ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', ""), ["--executor", "ray"], "--executor 'ray'"),
        (ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', ""), ["--executor", "dask"], "needs --scheduler"),
        (ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', ""), ["--scheduler", "tcp://x:1"], "is for --executor dask"),
        (ISSUE_EXAMPLE.replace('"maps/my_map.toml"', '"a\\u0000b.toml"'), [], "scenario 'a\\x00b.toml'"),  # resolve()
        (ISSUE_EXAMPLE.replace('"maps/my_map.toml"', '"~nosuchuser/a.toml"'), [], "scenario '~nosuchuser/a.toml'"),
    ],
)
def test_the_sweep_command_exits_2_before_making_any_folder(
    tmp_path: Path, spec_text: str, args: list[str], named: str
) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(spec_text)
    out = tmp_path / "out"
    done = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(out), *args])
    assert done.exit_code == 2, done.output
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and named in lines[0], done.stderr
    assert not out.exists()


SAME_RUN_TWICE = """
name = "twice"
runs = 2
scenarios = ["sim1"]
policies = ["pvfh"]
grid = { "walk.sigma_r_m" = [5.0] }
[[parts]]
name = "plain"
[[parts]]
name = "capped"
max_steps = %s
"""


@pytest.mark.parametrize("part_b", ["max_steps = 200", "robots = [1]"])
def test_two_parts_that_make_the_same_run_are_refused_before_any_folder(tmp_path: Path, part_b: str) -> None:
    """sim1's own cap is 200 steps and its size 1 robot: a part that gives them makes the other part's runs
    under another name, which the sweep report's tables and phase map would count twice."""
    spec = tmp_path / "s.toml"
    spec.write_text(SAME_RUN_TWICE.replace("max_steps = %s", part_b))
    out = tmp_path / "out"
    done = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(out)])
    assert done.exit_code == 2, done.output
    line = done.stderr.strip()
    assert line.startswith("error: spec ") and "(part 'plain') and sim1-pvfh-" in line and "are the same run" in line
    assert not out.exists()
    spec.write_text(SAME_RUN_TWICE % "199")
    assert CliRunner().invoke(app, ["sweep", str(spec), "--out", str(out), "--dry-run"]).exit_code == 0


def test_a_missing_spec_and_an_unreachable_scheduler_exit_2(tmp_path: Path) -> None:
    runner = CliRunner()
    done = runner.invoke(app, ["sweep", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")])
    assert done.exit_code == 2 and "cannot read" in done.stderr
    spec = tmp_path / "s.toml"
    spec.write_text(ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', ""))
    args = ["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "dask", "--scheduler", "tcp://127.0.0.1:9"]
    unreachable = runner.invoke(app, args)
    assert unreachable.exit_code == 2 and "--scheduler tcp://127.0.0.1:9: cannot connect" in unreachable.stderr
    for scheduler in ("tcp://127.0.0.1:" + "9" * 5000, "tcp://" + "a" * 64 + ":8786"):  # int()'s, idna's ValueError
        args[-1] = scheduler
        refused = runner.invoke(app, args)
        assert refused.exit_code == 2 and refused.stderr.startswith(f"error: --scheduler {scheduler}: cannot connect")
    assert not (tmp_path / "o").exists()


def test_the_shipped_specs_load_and_check() -> None:
    for name in ("paper", "trap"):
        spec = load_spec(name)
        check_jobs(spec, spec_jobs(spec))
    trap = load_spec("trap")
    assert trap.inproc and trap.runs >= 30 and trap.report.reference == "pvfh"
    assert set(trap.keys) == {"obstacles.0.depth_m", "obstacles.0.width_m", "pvfh.spread_deg", "pvfh.scope"}


INT_GRID = """
name = "ints"
runs = 1
scenarios = ["sim1"]
policies = ["pvfh"]
[grid]
"walk.sigma_r_m" = [4, 6.0]
"pvfh.sectors" = [36]
"""


def test_a_grid_integer_of_a_float_field_is_the_float_its_runs_record() -> None:
    """A job's overrides are its log's (`RunConfig.override_texts`): the live report's grid points and a
    report rebuilt from runs.parquet read alike; an integer field keeps its integer."""
    jobs = spec_jobs(parse_spec(INT_GRID, "s.toml"))
    assert [j.overrides for j in jobs] == [
        ("walk.sigma_r_m=4.0", "pvfh.sectors=36"),
        ("walk.sigma_r_m=6.0", "pvfh.sectors=36"),
    ]
    assert [j.name for j in jobs] == [
        "sim1-pvfh-walk.sigma_r_m_4.0-pvfh.sectors_36-s1",
        "sim1-pvfh-walk.sigma_r_m_6.0-pvfh.sectors_36-s1",
    ]
    assert all(j.config().override_texts == j.overrides for j in jobs)


def test_a_scenario_file_edited_between_two_sweeps_of_one_process_is_read_again(tmp_path: Path) -> None:
    from pvfh_swarm.config.loader import shipped_path
    from pvfh_swarm.experiments.jobs import reread_scenarios

    path = tmp_path / "map.toml"
    path.write_text(shipped_path("sim1").read_text(encoding="utf-8"), encoding="utf-8")
    spec = parse_spec(INT_GRID.replace('["sim1"]', f'["{path}"]'), "s.toml")
    check_jobs(spec, spec_jobs(spec))
    path.write_text(path.read_text(encoding="utf-8").replace("robots = 1", "robots = 0"), encoding="utf-8")
    reread_scenarios()
    with pytest.raises(SpecError, match="robots"):
        check_jobs(spec, spec_jobs(spec))


@pytest.mark.parametrize("scheduler", ["tcp://127.0.0.1", "nope", "127.0.0.1:1", "tls://127.0.0.1"])
def test_a_scheduler_address_of_no_scheme_or_no_port_is_one_line_at_once(tmp_path: Path, scheduler: str) -> None:
    """Such an address reached Dask's Client, whose half-built self then waited a minute at exit and printed a
    traceback (or, without a scheme, retried for its 30 s): now one line, refused before it is tried."""
    import subprocess
    import sys

    spec = tmp_path / "s.toml"
    spec.write_text(ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', ""))
    argv = [sys.executable, "-m", "pvfh_swarm.experiments.cli", "sweep", str(spec), "--out", str(tmp_path / "o")]
    done = subprocess.run([*argv, "--executor", "dask", "--scheduler", scheduler], capture_output=True, text=True,
                          timeout=20, check=False)  # fmt: skip
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"error: --scheduler {scheduler}: expected")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--executor", "nope"], "--executor 'nope'"),
        (["--scheduler", "tcp://127.0.0.1:9"], "--scheduler is for --executor dask"),
        (["--shared-logs"], "--shared-logs is for --executor dask"),
        (["--out", "AFILE"], "is not a folder"),
    ],
)
def test_a_dry_run_refuses_what_the_run_would(tmp_path: Path, args: list[str], named: str) -> None:
    """A dry run is how a command is checked before a cluster run: its flags and --out are refused as the run's
    would be (only the cluster is not asked)."""
    spec = tmp_path / "s.toml"
    spec.write_text(ISSUE_EXAMPLE.replace(', "maps/my_map.toml"', ""))
    afile = tmp_path / "afile"
    afile.write_text("")
    argv = ["sweep", str(spec), "--dry-run", "--out", str(tmp_path / "o")]
    done = CliRunner().invoke(app, [*argv, *(str(afile) if a == "AFILE" else a for a in args)])
    lines = done.stderr.strip().splitlines()
    assert done.exit_code == 2 and len(lines) == 1 and named in lines[0], done.output
    assert not (tmp_path / "o").exists()
