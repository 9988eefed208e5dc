"""A sweep's outputs: runs.parquet and steps.parquet, the summary by grid point, REPORT.md, the phase tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from pvfh_swarm.analysis.stats import fisher_exact
from pvfh_swarm.experiments.cli import app
from pvfh_swarm.experiments.phase import holm, phase_map, reference_tests, verdict_md, winners
from pvfh_swarm.experiments.report import runs_from_parquet
from pvfh_swarm.experiments.tables import SweepRun, fmt_value, pool, scenario_labels, series_name

pl = pytest.importorskip("polars")
pd = pytest.importorskip("pandas")

SPEC = """
name = "small"
description = "two depths, two widths, two policies"
runs = 2
inproc = true
scenarios = ["sim1"]
max_steps = 40

[report]
phase_map = ["obstacles.0.width_m", "obstacles.0.depth_m"]
reference = "pvfh"

[[parts]]
name = "others"
policies = ["backstep"]
grid = { "obstacles.0.depth_m" = [3.0, 5.5], "obstacles.0.width_m" = [6.0, 8.0] }

[[parts]]
name = "pvfh"
policies = ["pvfh"]
[parts.grid]
"obstacles.0.depth_m" = [3.0, 5.5]
"obstacles.0.width_m" = [6.0, 8.0]
"pvfh.scope" = ["always", "on_contact"]
"""


def test_holm_adjusts_step_down_in_the_order_given() -> None:
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])
    assert holm([]) == []


def _runs(policy: str, point: dict[str, str], successes: int, n: int = 30) -> list[SweepRun]:
    values = {"x": float(point["x"]), "y": float(point["y"])}
    won = [i < successes for i in range(n)]
    return [SweepRun("sim1", policy, point, values, w, False, 50 if w else None) for w in won]


def test_the_reference_beats_every_other_policy_only_where_every_difference_survives_holm() -> None:
    runs: list[SweepRun] = []
    for x, y, ref, others in (("1", "1", 30, (0, 2)), ("2", "1", 30, (0, 28)), ("1", "2", 10, (10, 10))):
        runs += _runs("pvfh", {"x": x, "y": y}, ref)
        runs += _runs("stress", {"x": x, "y": y}, others[0])
        runs += _runs("vfh", {"x": x, "y": y}, others[1])
    pm = phase_map(runs, "x", "y")
    assert pm.xs == (1.0, 2.0) and pm.ys == (1.0, 2.0)
    tests = reference_tests(pm, "pvfh")
    assert len(tests) == 2 * 3
    strong = next(t for t in tests if t.point == (1.0, 1.0) and t.other.policy == "vfh")
    assert strong.p_value == pytest.approx(fisher_exact(30, 0, 2, 28))
    assert strong.p_holm == pytest.approx(min(1.0, strong.p_value * 6))  # the smallest p of 6 tests
    won = winners(pm, tests)
    assert list(won) == [("sim1", (1.0, 1.0))]
    text = verdict_md(pm, tests, "pvfh")
    assert text.startswith("**pvfh beats every other policy significantly at 1 of 3 points**: y = 1, x = 1.")
    assert "6 comparisons" in text and "Holm-corrected" in text
    none = verdict_md(pm, [t for t in tests if t.point != (1.0, 1.0)], "pvfh")
    assert none.startswith("**Nowhere: at none of the 3 points")


def test_cells_pool_runs_and_series_name_the_rest_of_the_point() -> None:
    runs = _runs("pvfh", {"x": "1", "y": "1"}, 3, n=5)
    failed = SweepRun("sim1", "pvfh", {}, {}, False, True, None)
    cell = pool([*runs, failed])
    assert (cell.successes, cell.finished, cell.failed, cell.rate) == (3, 5, 1, 0.6)
    low, high = cell.rate_ci() or (0.0, 0.0)
    assert 0.2 < low < 0.6 < high < 0.95
    point = {"obstacles.0.depth_m": "3.0", "pvfh.scope": "always"}
    assert series_name("pvfh", point, ("obstacles.0.depth_m",)) == "pvfh[scope=always]"
    assert series_name("stress", {"obstacles.0.depth_m": "3.0"}, ("obstacles.0.depth_m",)) == "stress"


@pytest.mark.timeout(240)
def test_a_sweep_writes_its_parquet_tables_and_report(tmp_path: Path) -> None:
    spec = tmp_path / "small.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    done = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(out), "--jobs", "1"])
    assert done.exit_code == 0, done.output
    runs = pl.read_parquet(out / "runs.parquet")
    assert runs.height == 2 * 4 * 3
    for column in ("spec", "part", "scenario", "policy", "robots", "seed", "success", "steps", "final_coverage"):
        assert column in runs.columns
    for column in ("robots_reached", "robots_lost", "failed", "truncated", "path"):
        assert column in runs.columns
    assert set(runs["spec"]) == {"small"} and set(runs["part"]) == {"others", "pvfh"}
    assert sorted(set(runs["obstacles.0.depth_m"])) == [3.0, 5.5]
    assert runs.filter(pl.col("policy") == "backstep")["pvfh.scope"].null_count() == 8
    assert sorted(set(runs.filter(pl.col("policy") == "pvfh")["pvfh.scope"])) == ["always", "on_contact"]
    assert pd.read_parquet(out / "runs.parquet").shape == runs.shape
    steps = pl.read_parquet(out / "steps.parquet")
    assert set(steps["run"]) == set(runs["run"]) and {"x_m", "y_m", "heading_rad", "contact", "coverage"} <= set(
        steps.columns
    )
    groups = runs.group_by(["scenario", "policy", "variant"]).len()
    assert groups.height == 4 + 8 and set(groups["len"]) == {2}
    report = (out / "REPORT.md").read_text()
    for key in ("obstacles.0.depth_m", "obstacles.0.width_m", "pvfh.scope"):
        assert f"### `{key}`" in report
        assert (out / f"fig_sweep_{key.replace('.', '_')}.png").is_file()
    assert "## Phase map" in report and (out / "fig_phase_map.png").is_file()
    assert "## Where pvfh beats every other policy" in report and "8 comparisons" in report
    assert "| sim1 | backstep | 3 | 4 | 0 |" in report  # pooled over the widths: 2 x 2 runs
    rerun = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(out), "--jobs", "1"])
    assert rerun.exit_code == 0 and "skipping 24 of 24 jobs" in rerun.stdout
    tail = report.split("## Phase map", 1)[1]
    assert (out / "REPORT.md").read_text().split("## Phase map", 1)[1] == tail  # same logs, same sections
    assert pl.read_parquet(out / "runs.parquet").equals(runs)


TWO_CAPS = """
name = "caps"
runs = 2
inproc = true
scenarios = ["sim1"]
policies = ["pvfh", "stress"]
grid = { "walk.sigma_r_m" = [4.0, 5.0], "pvfh.spread_deg" = [0.0] }
[report]
phase_map = ["walk.sigma_r_m", "pvfh.spread_deg"]
reference = "pvfh"
[[parts]]
name = "short"
max_steps = 2
[[parts]]
name = "long"
max_steps = 200
"""


def test_runs_of_two_step_caps_are_two_cells_in_every_table_and_test(tmp_path: Path) -> None:
    """A 2-step cap makes every run fail its goal, a 200-step one lets some reach it: pooled, one table row
    (and one Fisher test) would mix the two; each row and map series is of one cap, named in its label."""
    spec = tmp_path / "caps.toml"
    spec.write_text(TWO_CAPS)
    out = tmp_path / "out"
    done = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(out), "--jobs", "1", "--no-figures"])
    assert done.exit_code == 0, done.output
    report = (out / "REPORT.md").read_text()
    spread = report.split("### `pvfh.spread_deg`", 1)[1].split("##", 1)[0]
    rows = [line.split(" | ")[:6] for line in spread.splitlines() if line.startswith("| sim1")]
    assert sorted(rows) == [
        ["| sim1 (2 steps)", "pvfh", "0", "4", "0", "0% (0/4)"],
        ["| sim1 (2 steps)", "stress", "0", "4", "0", "0% (0/4)"],
        *sorted(r for r in rows if r[0] == "| sim1 (200 steps)")]  # fmt: skip
    assert sorted(r[1] for r in rows if r[0] == "| sim1 (200 steps)") == ["pvfh", "stress"]
    assert "| sim1 | " not in report.split("## Every group", 1)[0]
    runs = runs_from_parquet(out / "runs.parquet", ("walk.sigma_r_m", "pvfh.spread_deg"))
    pm = phase_map(runs, "walk.sigma_r_m", "pvfh.spread_deg")
    assert sorted({s.scenario for s in pm.series}) == ["sim1 (2 steps)", "sim1 (200 steps)"]
    assert all(t.reference.scenario == t.other.scenario for t in reference_tests(pm, "pvfh"))
    assert {sum(pm.cells[s][p].finished for p in pm.cells[s]) for s in pm.series} == {4}
    table = pl.read_parquet(out / "runs.parquet")
    repeat = table.head(1).with_columns(
        pl.lit(table["path"][0]).alias("duplicate_of"), pl.lit(99, dtype=pl.Int64).alias("run")
    )
    pl.concat([table, repeat]).write_parquet(tmp_path / "repeated.parquet")
    assert len(runs_from_parquet(tmp_path / "repeated.parquet", ("walk.sigma_r_m",))) == len(runs) == 16


def test_logs_of_another_shard_made_before_an_edit_of_the_scenario_are_left_out_and_said(tmp_path: Path) -> None:
    """Shard 1 after the map file was edited reruns its own jobs; shard 2's logs are of the file before the
    edit: they are left out of every table and the report says so, until shard 2 is rerun too."""
    from pvfh_swarm.config.loader import shipped_path

    scenario = tmp_path / "m.toml"
    sim1 = shipped_path("sim1").read_text(encoding="utf-8")
    scenario.write_text(sim1, encoding="utf-8")
    spec = tmp_path / "s.toml"
    spec.write_text(f'name = "edit"\nruns = 2\ninproc = true\nscenarios = ["{scenario}"]\npolicies = ["pvfh"]\n'
                    'max_steps = 30\ngrid = { "pvfh.spread_deg" = [0.0] }\n')  # fmt: skip
    out = tmp_path / "out"
    argv = ["sweep", str(spec), "--out", str(out), "--jobs", "1", "--no-figures"]
    assert CliRunner().invoke(app, argv).exit_code == 0
    assert "stale" not in (out / "REPORT.md").read_text()
    edited = sim1.replace("sigma_r_m = 5.0", "sigma_r_m = 2.0")
    assert edited != sim1
    scenario.write_text(edited, encoding="utf-8")
    done = CliRunner().invoke(app, [*argv, "--shard", "1/2"])
    assert done.exit_code == 0, done.output
    assert "left out 1 stale logs (not of their job as the spec is now: rerun them): " in done.stdout
    assert done.stdout.split("rerun them): ", 1)[1].split("\n", 1)[0].endswith("-s2.mcap")
    assert "**1 stale logs left out**" in (out / "REPORT.md").read_text()
    runs = pl.read_parquet(out / "runs.parquet")
    assert (runs.height, list(runs["seed"])) == (1, [1])
    again = CliRunner().invoke(app, [*argv, "--shard", "2/2"])
    assert again.exit_code == 0 and "stale" not in again.stdout and "stale" not in (out / "REPORT.md").read_text()
    assert pl.read_parquet(out / "runs.parquet").height == 2


def test_scenario_labels_name_size_and_cap_only_where_a_scenarios_runs_differ() -> None:
    runs = [("sim2", 3, 30), ("sim2", 10, 30), ("sim1", 1, 40), ("sim1", 1, 40), ("sec3", 7, 10), ("sec3", 1, 1)]
    assert scenario_labels(runs) == [
        "sim2 (3 robots)", "sim2 (10 robots)", "sim1", "sim1", "sec3 (7 robots, 10 steps)",
        "sec3 (1 robot, 1 step)"]  # fmt: skip


@pytest.mark.timeout(240)
def test_shards_in_folders_of_their_own_gathered_into_one_are_complete_there(tmp_path: Path) -> None:
    # docs/DEPLOY.md's SLURM recipe: one --out per array task (a sweep locks its --out, so tasks sharing
    # one would be refused), then their logs in one folder, where the sweep runs nothing and analyses all.
    import shutil

    spec = tmp_path / "tiny.toml"
    spec.write_text(
        'name = "tiny"\nruns = 2\ninproc = true\nscenarios = ["sim1"]\nmax_steps = 20\n\n'
        '[[parts]]\nname = "one"\npolicies = ["pvfh", "backstep"]\n'
    )
    runner = CliRunner()
    for k in (1, 2):
        args = ["sweep", str(spec), "--out", str(tmp_path / f"shard-{k}"), "--shard", f"{k}/2", "--no-analyze"]
        done = runner.invoke(app, [*args, "--jobs", "1"])
        assert done.exit_code == 0, done.output
    gathered = tmp_path / "all" / "logs"
    gathered.mkdir(parents=True)
    for log in sorted(tmp_path.glob("shard-*/logs/*")):
        shutil.copy2(log, gathered / log.name)
    done = runner.invoke(app, ["sweep", str(spec), "--out", str(tmp_path / "all"), "--jobs", "1", "--no-figures"])
    assert done.exit_code == 0, done.output
    assert "skipping 4 of 4 jobs" in done.stdout
    assert pl.read_parquet(tmp_path / "all" / "runs.parquet").height == 4


def test_grid_values_are_short_but_never_one_label_for_two() -> None:
    assert [fmt_value(v) for v in (3.0, 5.5, 0.25, 1e-05, None, "always", 36)] == [
        "3", "5.5", "0.25", "1e-05", "-", "always", "36"]  # fmt: skip
    assert len({fmt_value(v) for v in (1.0000001, 1.0000002, 1.0)}) == 3
    assert len({fmt_value(v) for v in (123456.7, 123457.1)}) == 2
    assert fmt_value(float("inf")) == "inf"


def test_a_log_of_its_job_written_by_another_version_is_not_stale(tmp_path: Path) -> None:
    """A worker of another package version wrote the job's run: it is the job's (the analysis keeps versions
    apart); the same log read after its scenario file changed is not."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from pvfh_swarm.config.loader import shipped_path
    from pvfh_swarm.experiments.jobs import reread_scenarios, spec_jobs
    from pvfh_swarm.experiments.spec import parse_spec
    from pvfh_swarm.experiments.sweep import stale_logs
    from pvfh_swarm.orchestrator.log.format import RUN_METADATA

    scenario = tmp_path / "m.toml"
    sim1 = shipped_path("sim1").read_text(encoding="utf-8")
    scenario.write_text(sim1, encoding="utf-8")
    text = f'name = "v"\nruns = 1\ninproc = true\nscenarios = ["{scenario}"]\npolicies = ["pvfh"]\nmax_steps = 20\n'
    spec_file = tmp_path / "s.toml"
    spec_file.write_text(text)
    out = tmp_path / "out"
    assert CliRunner().invoke(app, ["sweep", str(spec_file), "--out", str(out), "--no-figures"]).exit_code == 0
    (job,) = spec_jobs(parse_spec(text, str(spec_file)))
    log = job.log(out / "logs")
    other = tmp_path / "other.mcap"
    with log.open("rb") as f, other.open("wb") as g:
        reader, writer = make_reader(f), Writer(g)
        writer.start()
        for record in reader.iter_metadata():
            meta = dict(record.metadata)
            if record.name == RUN_METADATA:
                meta["package_version"] = "0+elsewhere"
            writer.add_metadata(record.name, meta)
        for a in reader.iter_attachments():
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        writer.finish()
    assert stale_logs([(job, log), (job, other)], 2.0) == []
    scenario.write_text(sim1.replace("sigma_r_m = 5.0", "sigma_r_m = 2.0"), encoding="utf-8")
    reread_scenarios()
    assert stale_logs([(job, log), (job, other)], 2.0) == sorted([log, other])
