"""What pvfh-analyze writes (tables, figures, Parquet), its usage errors, and its missing-extra message."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pandas as pd
import polars as pl
import pytest
from _analysis_logs import spec, summary_rows, write_goal_log
from typer.testing import CliRunner

from pvfh_swarm.analysis.cli import analyze
from pvfh_swarm.analysis.cli import app as analyze_app
from pvfh_swarm.analysis.errors import INSTALL_HINT
from pvfh_swarm.analysis.export import SUMMARY_CSV_COLUMNS, summary_csv
from pvfh_swarm.analysis.parquet import RUNS_PARQUET, STEPS_PARQUET, write_parquet
from pvfh_swarm.analysis.reading import load_dataset
from pvfh_swarm.orchestrator.inproc import run_logged

EXPECTED_FIGURES = [
    f"fig_{kind}_{scen}.{ext}"
    for kind in ("trajectories", "coverage_map", "coverage")
    for scen in ("sim1", "sim2")
    for ext in ("png", "svg")
] + ["fig_steps.png", "fig_steps.svg"]


@pytest.fixture
def hand_logs(tmp_path: Path) -> Path:
    """Five sim1 runs: pvfh goal at 10 and 20, stress at 12, one pvfh run the world was killed in, one variant."""
    d = tmp_path / "hand"
    d.mkdir()
    write_goal_log(d / "a.mcap", spec("sim1", "pvfh", 1, 30), 10, 10)
    write_goal_log(d / "b.mcap", spec("sim1", "pvfh", 2, 30), 20, 20, result="event")
    write_goal_log(d / "c.mcap", spec("sim1", "stress", 1, 30), 12, 12, hostile=1)
    write_goal_log(d / "d.mcap", spec("sim1", "pvfh", 3, 30), None, 6, result="none", world_killed_at=6)
    write_goal_log(d / "e.mcap", spec("sim1", "pvfh", 1, 30, ("pvfh.scope=on_contact",)), 7, 7)
    return d


def test_every_figure_is_produced_for_a_small_real_sweep(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    for scen, cap in (("sim1", 40), ("sim2", 25)):
        for policy in ("pvfh", "stress"):
            for seed in (1, 2):
                run = spec(scen, policy, seed, cap)
                run_logged(run, logs / f"{run.run_id}.mcap")
    out = tmp_path / "out"
    result = analyze([logs], out)
    assert len(result.dataset.runs) == 8
    for name in [*EXPECTED_FIGURES, "table.md", "table.csv", "table.json", "pairwise.md", "pairwise.json"]:
        f = out / name
        assert f.is_file() and f.stat().st_size > 0, name
    assert not (out / RUNS_PARQUET).exists()  # only with --parquet
    rows = json.loads((out / "table.json").read_text())
    for key in ("scenario", "policy", "runs", "successes", "success_rate", "steps_mean", "steps_std"):
        assert all(key in r for r in rows)
    assert all(r["steps_ci95"] is None or len(r["steps_ci95"]) == 2 for r in rows)
    assert {"robots_lost", "truncated_logs", "failed_runs"} <= set(rows[0])
    # What the figures show, read from the SVGs (matplotlib keeps each text as a comment):
    # one path per robot per panel with a vertex per step, the panels' and lines' labels,
    # and each group's successes/finished runs over its box.
    for scen, robots, cap in (("sim1", 1, 40), ("sim2", 10, 25)):
        traj = (out / f"fig_trajectories_{scen}.svg").read_text()
        assert robot_paths(traj) == [cap + 1] * (2 * robots), scen
        assert {"pvfh (seed 1)", "stress (seed 1)"} <= svg_texts(traj)
        curves = (out / f"fig_coverage_{scen}.svg").read_text()
        assert {"pvfh (n=2)", "stress (n=2)"} <= svg_texts(curves)
        assert sorted(n for n in path_vertices(curves) if n > 10) == [cap + 1, cap + 1]  # the two medians
        cover = (out / f"fig_coverage_map_{scen}.svg").read_text()
        assert cover.count("<image ") == 3, scen  # one heat map per policy, and the colour bar
    steps_texts = svg_texts((out / "fig_steps.svg").read_text())
    assert {f"{r['successes']}/{r['runs'] - r['failed_runs']}" for r in rows} <= steps_texts


def svg_texts(svg: str) -> set[str]:
    """The texts of a matplotlib SVG (each drawn as paths, with the text in a comment)."""
    return set(re.findall(r"<!-- (.*?) -->", svg))


def path_vertices(svg: str) -> list[int]:
    """The number of vertices of every path."""
    return [d.count("L ") + 1 for d in re.findall(r'<path d="([^"]*)"', svg)]


def robot_paths(svg: str) -> list[int]:
    """The vertices of every robot path of a trajectories figure (drawn 0.8 wide at alpha 0.85)."""
    found = re.findall(r'<path d="([^"]*)"[^>]*style="([^"]*)"', svg)
    return [d.count("L ") + 1 for d, style in found if "stroke-opacity: 0.85; stroke-width: 0.8" in style]


def test_cli_errors_exit_2_with_a_message(tmp_path: Path) -> None:
    runner = CliRunner()
    empty = tmp_path / "empty"
    empty.mkdir()
    res = runner.invoke(analyze_app, [str(empty), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "no MCAP files" in res.output and str(empty) in res.output
    junk = tmp_path / "notes.txt"
    junk.write_text("not a log")
    res = runner.invoke(analyze_app, [str(junk), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "not an MCAP file" in res.output and str(junk) in res.output
    res = runner.invoke(analyze_app, [str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "no such file" in res.output


@pytest.mark.parametrize(
    ("path", "out", "named"),
    [
        ("fifo", "o", "fifo: not a file or folder"),  # a named pipe: no log can be read from one
        ("x" * 300, "o", "x: cannot be read: File name too long"),  # ENAMETOOLONG from exists()
        ("logs", "afile", "--out {tmp}/afile: {tmp}/afile is not a folder"),
        ("logs", "afile/o", "--out {tmp}/afile/o: {tmp}/afile is not a folder"),
        ("logs", "x" * 300, "x: File name too long"),
    ],
)
def test_a_path_or_out_that_cannot_be_used_is_refused_before_anything_is_written(
    tmp_path: Path, path: str, out: str, named: str
) -> None:
    """Refused before a log is read (exit 2, one line, nothing made), not a traceback or a folder half-written."""
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "afile").write_text("a file")
    (tmp_path / "logs").mkdir()
    write_goal_log(tmp_path / "logs" / "a.mcap", spec("sim1", "pvfh", 1, 30), 10, 10)
    before = sorted(tmp_path.rglob("*"))
    res = CliRunner().invoke(analyze_app, [str(tmp_path / path), "--out", str(tmp_path / out), "--no-figures"])
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1, (res.output, res.exception)
    assert lines[0].startswith("error: ") and named.format(tmp=tmp_path) in lines[0], lines
    assert sorted(tmp_path.rglob("*")) == before


def test_cli_skips_a_corrupt_file_and_marks_the_failed_run(hand_logs: Path, tmp_path: Path) -> None:
    (hand_logs / "zz-corrupt.mcap").write_bytes(b"garbage, not an mcap file")
    out = tmp_path / "o"
    res = CliRunner().invoke(analyze_app, [str(hand_logs), "--out", str(out), "--no-figures"])
    assert res.exit_code == 0, res.output
    assert "skipped" in res.output and "zz-corrupt.mcap" in res.output
    assert "failed (world killed at step 6" in res.output and "d.mcap" in res.output
    # runs, failed, successes, success rate: the killed run is counted, not a trial.
    assert "| sim1 | pvfh | max_steps=30 | 3 | 1 | 2 | 100% |" in res.output
    rows = json.loads((out / "table.json").read_text())
    assert sum(r["runs"] for r in rows) == 5 and sum(r["failed_runs"] for r in rows) == 1
    runs_md = (out / "runs.md").read_text()
    assert "world killed at step 6 (--kill at step 6)" in runs_md


def test_parquet_tables_read_back_with_polars_and_pandas(hand_logs: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    res = CliRunner().invoke(analyze_app, [str(hand_logs), "--out", str(out), "--no-figures", "--parquet"])
    assert res.exit_code == 0, res.output
    ds = load_dataset(sorted(hand_logs.glob("*.mcap")))
    runs = pl.read_parquet(out / RUNS_PARQUET)
    assert runs.height == len(ds.runs)
    for r, got in zip(ds.runs, runs.iter_rows(named=True), strict=True):
        assert got["run"] == r.run and got["run_id"] == r.run_id and got["path"] == r.path
        assert (got["scenario"], got["policy"], got["variant"], got["seed"]) == (
            r.scenario,
            r.policy,
            r.variant,
            r.seed,
        )
        assert (got["robots"], got["max_steps"], got["transport"]) == (r.robots, r.max_steps, r.transport)
        assert got["overrides"] == list(r.overrides)
        assert (got["success"], got["steps"], got["final_coverage"]) == (r.success, r.steps, r.final_coverage)
        assert (got["robots_reached"], got["robots_lost"]) == (len(r.robot_steps), r.robots_lost)
        assert (got["failed"], got["failure"], got["truncated"]) == (r.failed, r.failure, r.truncated)
        assert {s["robot"]: s["step"] for s in got["robot_steps"]} == dict(r.robot_steps)
    killed = runs.filter(pl.col("failed"))
    assert killed["failure"].to_list() == ["world killed at step 6 (--kill at step 6)"]
    assert runs.schema["steps"] == pl.Int64 and runs.schema["failure"] == pl.String
    steps = pl.read_parquet(out / STEPS_PARQUET)
    assert steps.columns[:3] == ["run", "step", "robot"]
    assert steps.height == len(ds.steps)
    for name, column in ds.steps.columns().items():
        got_col = steps[name].to_numpy()
        assert got_col.tolist() == column.tolist() or all(
            (a == b) or (math.isnan(a) and math.isnan(b)) for a, b in zip(got_col, column, strict=True)
        ), name
    # pandas reads the same files (through pyarrow).
    frame = pd.read_parquet(out / RUNS_PARQUET)
    assert frame["run_id"].tolist() == [r.run_id for r in ds.runs]
    assert int(frame["failed"].sum()) == 1
    assert len(pd.read_parquet(out / STEPS_PARQUET)) == len(ds.steps)


def test_write_parquet_takes_extra_per_run_columns(hand_logs: Path, tmp_path: Path) -> None:
    ds = load_dataset(sorted(hand_logs.glob("*.mcap")))
    n = len(ds.runs)
    extra = {"spec": ["trap-depth"] * n, "obstacles.0.depth_m": [3.0 + i for i in range(n)]}
    runs_path, steps_path = write_parquet(ds.runs, ds.steps, tmp_path / "p", extra)
    runs = pl.read_parquet(runs_path)
    assert runs.columns[-2:] == ["spec", "obstacles.0.depth_m"]
    assert runs["obstacles.0.depth_m"].to_list() == [3.0 + i for i in range(n)]
    assert steps_path.is_file()
    assert not list((tmp_path / "p").glob(".*partial"))
    with pytest.raises(ValueError, match="'policy'"):
        write_parquet(ds.runs, ds.steps, tmp_path / "q", {"policy": ["x"] * n})
    with pytest.raises(ValueError, match="2 values"):
        write_parquet(ds.runs, ds.steps, tmp_path / "q", {"spec": ["a", "b"]})


# ---------------------------------------------------------------- without the [analysis] extra

REFUSE = """
import importlib.abc, sys

class RefuseAnalysisExtra(importlib.abc.MetaPathFinder):
    # As if pip had installed pvfh-swarm without [analysis]: these cannot be imported.
    NAMES = ("matplotlib", "scipy", "pyarrow")

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in self.NAMES:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, RefuseAnalysisExtra())
"""


def _without_extra(tmp_path: Path, tool: str, args: list[str]) -> subprocess.CompletedProcess[str]:
    site = tmp_path / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(REFUSE)
    env = {**os.environ, "PYTHONPATH": str(site)}
    exe = Path(sys.executable).with_name(tool)
    assert exe.is_file(), f"{tool} is not installed beside {sys.executable}"
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)


def test_without_the_extra_pvfh_analyze_exits_2_naming_it(hand_logs: Path, tmp_path: Path) -> None:
    done = _without_extra(tmp_path, "pvfh-analyze", [str(hand_logs), "--out", str(tmp_path / "o")])
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and INSTALL_HINT in lines[0] and "matplotlib" in lines[0] and "scipy" in lines[0]
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "o").exists()


def test_without_the_extra_a_run_works_and_the_experiment_analysis_exits_2(tmp_path: Path) -> None:
    run = _without_extra(
        tmp_path, "pvfh-orchestrate", ["--inproc", "--scenario", "sim1", "--max-steps", "5", "--out", "runs"]
    )
    assert run.returncode == 0, run.stderr
    assert len(list((tmp_path / "runs").glob("*.mcap"))) == 1
    args = ["paper", "--runs", "1", "--inproc", "--parts", "main", "--max-steps", "3", "--out", "exp"]
    exp = _without_extra(tmp_path, "pvfh-experiment", args)
    assert exp.returncode == 2, exp.stderr
    assert exp.stderr.strip().splitlines()[-1].endswith(INSTALL_HINT) and "Traceback" not in exp.stderr


def test_the_core_install_requires_no_plotting_statistics_or_dataframe_library() -> None:
    heavy = {"matplotlib", "scipy", "pyarrow", "polars", "pandas"}
    core = [r for r in metadata.requires("pvfh-swarm") or [] if "extra ==" not in r]
    names = {r.split(";")[0].split("[")[0].split(">")[0].split("<")[0].split("=")[0].strip().lower() for r in core}
    assert names and not names & heavy
    analysis = [r for r in metadata.requires("pvfh-swarm") or [] if 'extra == "analysis"' in r]
    assert {r.split(">")[0].strip() for r in analysis} == {"matplotlib", "scipy", "pyarrow"}


@pytest.mark.parametrize("folder", ["results", "results/share", "results/trap"])
def test_the_committed_summary_csvs_have_todays_columns_and_say_what_their_json_says(folder: str) -> None:
    """docs/results' table.csv files: the columns `summary_csv` writes now, and where a table.json stands beside
    one (the trap study has its runs.parquet instead), exactly the CSV of that JSON."""
    d = Path(__file__).resolve().parent.parent / "docs" / folder
    text = (d / "table.csv").read_text(encoding="utf-8")
    assert text.splitlines()[0].split(",") == list(SUMMARY_CSV_COLUMNS)
    if (d / "table.json").exists():
        assert text == summary_csv(summary_rows(d / "table.json"))


def test_a_forged_name_cannot_break_a_markdown_row_or_reach_the_terminal() -> None:
    from pvfh_swarm.analysis.export import _text

    assert _text("sim1") == "sim1" and _text("0-4=pvfh,5-9=stress") == "0-4=pvfh,5-9=stress"
    cell = _text("a|b\nc\x1b[31mX\u202e")
    assert cell == "a\\|b\\nc\\x1b[31mX\\u202e" and "\n" not in cell and "\x1b" not in cell
