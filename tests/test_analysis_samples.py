"""One sample per run: the analyser groups by the whole run record and counts a run logged twice once.

Real runs through the one runner (in-process, real MCAP logs): four runs of one seed and
one record plus a run with a planned kill are not "5 runs"; they are one base run
(counted once, its three repeats marked and reported) and one fault run in a group of
its own, its plan a variant column. Pace and deadline are variants too, and runs of
different package versions are not grouped together unless asked.
"""

from __future__ import annotations

import csv
import io
import subprocess
import sys
from pathlib import Path

import pytest
from _analysis_logs import spec, write_goal_log

from pvfh_swarm.analysis.reading import load_dataset
from pvfh_swarm.analysis.summary import summarize
from pvfh_swarm.config.faults import FaultPlan, KillPlan
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.runner import InProc, run

CAP = "max_steps=30"  # the runs' step cap, not sim2's own: a variant of every run here


def _run(folder: Path, run_id: str, **change: object) -> Path:
    config = RunConfig.from_scenario("sim2", run_id=run_id, policy="stress", seed=1, max_steps=30)
    result = run(config.replace(**change) if change else config, InProc(), folder)
    assert result.log is not None
    return Path(result.log)


def test_four_repeats_of_one_run_and_a_fault_run_are_two_groups_of_one(tmp_path: Path) -> None:
    logs = tmp_path / "runs"
    for i in range(4):
        _run(logs, f"same-{i}")
    kill = FaultPlan(kills=(KillPlan(0, 10),))
    _run(logs, "killed", faults=kill)
    data = load_dataset(sorted(logs.glob("*.mcap")))
    assert len(data.runs) == 5
    by_id = {r.run_id: r for r in data.runs}
    assert by_id["killed"].faults == "kill=0@10" and "kill=0@10" in by_id["killed"].variant
    assert [by_id[f"same-{i}"].duplicate_of for i in range(4)] == [None, *[by_id["same-0"].path] * 3]
    assert by_id["killed"].duplicate_of is None
    groups = {s.variant: s for s in summarize(data.runs)}
    assert sorted(groups) == ["max_steps=30", "max_steps=30,kill=0@10"]
    base = groups["max_steps=30"]
    assert (base.runs, base.duplicates, base.failed_runs) == (1, 3, 0)  # each of the four runs is this one
    assert groups["max_steps=30,kill=0@10"].runs == 1
    argv = [sys.executable, "-m", "pvfh_swarm.analysis.cli", str(logs), "--out", str(tmp_path / "out"), "--no-figures"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert sum(line.startswith(f"repeats {by_id['same-0'].path}") for line in done.stderr.splitlines()) == 3
    assert "3 repeats of another run counted once" in done.stderr
    assert "| 1 (+3 repeated, counted once) |" in done.stdout
    table = list(csv.DictReader(io.StringIO((tmp_path / "out" / "table.csv").read_text(encoding="utf-8"))))
    assert {(r["variant"], r["runs"], r["duplicates"]) for r in table} == {("max_steps=30", "1", "3"), (
        "max_steps=30,kill=0@10", "1", "0")}  # fmt: skip


def test_pace_and_deadline_are_variants(tmp_path: Path) -> None:
    logs = tmp_path / "runs"
    _run(logs, "plain")
    _run(logs, "paced", step_period_s=0.001)
    _run(logs, "deadline", step_deadline_s=0.5)
    _run(logs, "paced-near", step_period_s=0.001000001)  # six digits of it are 0.001's: not one group
    rows = {r.run_id: r for r in load_dataset(sorted(logs.glob("*.mcap"))).runs}
    assert (rows["plain"].variant, rows["paced"].variant, rows["deadline"].variant, rows["paced-near"].variant) == (
        CAP,
        f"{CAP},pace=0.001s",
        f"{CAP},deadline=0.5s",
        f"{CAP},pace=0.001000001s",
    )
    assert rows["paced"].pace_s == 0.001 and all(r.duplicate_of is None for r in rows.values())
    assert len(summarize(list(rows.values()))) == 4


def test_runs_of_two_package_versions_are_not_grouped_together_unless_asked(tmp_path: Path) -> None:
    real = _run(tmp_path, "real")  # this package's version
    hand = tmp_path / "hand.mcap"
    write_goal_log(hand, spec("sim2", "stress", 2, max_steps=30), None, 30)  # version "test"
    rows = load_dataset([real, hand]).runs
    assert sorted(r.variant.rsplit(",", 1)[-1] for r in rows) == sorted(
        [f"version={rows[0].package_version}", "version=test"]
    )
    assert len(summarize(rows)) == 2
    mixed = load_dataset([real, hand], mix_versions=True).runs
    assert [r.variant for r in mixed] == [CAP, CAP]
    (group,) = summarize(mixed)
    assert group.runs == 2


@pytest.mark.parametrize("failed_first", [True, False])
def test_of_repeats_a_finished_one_is_counted(tmp_path: Path, failed_first: bool) -> None:
    run_spec = spec("sim1", "pvfh", 1, max_steps=20)
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_goal_log(a if failed_first else b, run_spec, None, 5, failed="interrupted by SIGINT")
    write_goal_log(b if failed_first else a, run_spec, 7, 12)
    rows = load_dataset([a, b]).runs
    kept = [r for r in rows if r.duplicate_of is None]
    assert len(kept) == 1 and kept[0].success and not kept[0].failed
    (group,) = summarize(rows)
    assert (group.runs, group.failed_runs, group.successes, group.duplicates) == (1, 0, 1, 1)


def test_runs_of_two_protocol_versions_are_not_grouped_together_unless_asked(tmp_path: Path) -> None:
    # A protocol-3 log (committed as written) and the same record and seed run now: two digests, so not
    # a repeat; counted as two samples of one group, the one run would count twice.
    from pvfh_swarm.orchestrator.log.format import read_run_log
    from pvfh_swarm.protocol.messages import PROTOCOL_VERSION

    old = Path(__file__).parent / "data" / "old-protocol-v3.mcap"
    now = tmp_path / "now.mcap"
    run(read_run_log(old).config.replace(run_id="now"), InProc(), now)
    rows = load_dataset([old, now]).runs
    assert [r.protocol_version for r in rows] == [3, PROTOCOL_VERSION]
    assert all(r.duplicate_of is None for r in rows) and rows[0].digest != rows[1].digest
    assert [r.variant.rsplit(",", 1)[-1] for r in rows] == ["protocol=3", f"protocol={PROTOCOL_VERSION}"]
    assert [g.runs for g in summarize(rows)] == [1, 1]
    (group,) = summarize(load_dataset([old, now], mix_versions=True).runs)
    assert group.runs == 2


def test_a_repeated_mixed_run_is_one_sample_in_the_groups_table_and_the_figures(tmp_path: Path) -> None:
    # The summary counted a repeat once, but the groups table and the maps and curves drew it again.
    from pvfh_swarm.analysis.export import markdown_groups
    from pvfh_swarm.analysis.plots import figure_runs

    mixed = "0-3=pvfh,4-6=stress"
    for i in range(2):
        config = RunConfig.from_scenario("sec3", run_id=f"mixed-{i}", policy_map=mixed, seed=3, max_steps=12)
        assert run(config, InProc(), tmp_path).log is not None
    data = load_dataset(sorted(tmp_path.glob("*.mcap")))
    assert [r.duplicate_of is None for r in data.runs] == [True, False]
    rows = [line.split(" | ") for line in markdown_groups(data.runs).splitlines()[2:]]
    assert [(row[3], row[5]) for row in rows] == [("pvfh", "1"), ("stress", "1")]  # (group, runs)
    assert [row[6].split("/")[1] for row in rows] == ["4", "3"]  # robots over one run, not two
    chosen, drawn = figure_runs(data)
    assert chosen == {"sec3": "max_steps=12"} and drawn == {"sec3": {mixed: [0]}}


def test_a_run_of_a_map_file_that_only_gained_a_comment_and_prose_repeats_the_run_before(tmp_path: Path) -> None:
    # Its digest was of the file's text: the same seed of the same map, rerun after a comment was added,
    # was a second sample of one group (both had one variant), and counted twice.
    from pvfh_swarm.config.loader import shipped_path
    from pvfh_swarm.orchestrator.log.format import run_digest

    shipped = shipped_path("sim2").read_text(encoding="utf-8")
    commented = tmp_path / "sim2.toml"
    commented.write_text("# a comment\n" + shipped.replace('description = "', 'description = "edited: '))
    edited = tmp_path / "edited.toml"
    edited.write_text(shipped.replace("sigma_r_m = 4.5", "sigma_r_m = 4.25"))
    logs = tmp_path / "runs"
    configs = [
        RunConfig.from_scenario(scenario, run_id=f"r{i}", policy="stress", seed=1, max_steps=30)
        for i, scenario in enumerate(("sim2", str(commented), str(edited)))
    ]
    digests = [run_digest(c, "1.0") for c in configs]
    assert digests[0] == digests[1] != digests[2]
    for config in configs[:2]:
        run(config, InProc(), logs)
    rows = load_dataset(sorted(logs.glob("*.mcap"))).runs
    assert [r.duplicate_of is None for r in rows] == [True, False]
    (group,) = summarize(rows)
    assert (group.runs, group.duplicates) == (1, 1)


def test_runs_of_an_edited_scenario_file_are_not_grouped_with_the_runs_before_the_edit(tmp_path: Path) -> None:
    # The group key was the scenario's name: a recalibrated walk, rerun into the same folder, pooled with the
    # runs before it (its digest differs, so it was no repeat either), and its maps were drawn on the old map.
    from pvfh_swarm.config.loader import shipped_path

    shipped = shipped_path("sim2").read_text(encoding="utf-8")
    commented = tmp_path / "commented.toml"
    prose = shipped.replace('description = "', 'description = "edited: ').replace('label = "rock A', 'label = "rock a')
    assert prose.count("width_m = 20.0") == 1
    commented.write_text(
        "# only a comment, the prose and 20.0 as 20 are new\n" + prose.replace("width_m = 20.0", "width_m = 20")
    )
    edited = tmp_path / "edited.toml"
    edited.write_text(shipped.replace("sigma_r_m = 4.5", "sigma_r_m = 2.0"))
    logs = tmp_path / "runs"
    for seed, scenario in ((1, "sim2"), (2, str(commented)), (3, str(edited))):
        config = RunConfig.from_scenario(scenario, run_id=f"s{seed}", policy="stress", seed=seed, max_steps=30)
        assert config.scenario == "sim2"
        run(config, InProc(), logs)
    rows = {r.seed: r for r in load_dataset(sorted(logs.glob("*.mcap"))).runs}
    assert rows[1].scenario_digest == rows[2].scenario_digest != rows[3].scenario_digest
    assert rows[1].variant == rows[2].variant == f"{CAP},scenario={rows[1].scenario_digest}" != rows[3].variant
    summary = summarize(list(rows.values()))
    assert sorted(g.runs for g in summary) == [1, 2]
    # asked to: one group of three
    pooled = load_dataset(sorted(logs.glob("*.mcap")), mix_versions=True).runs
    assert [r.variant for r in pooled] == [CAP] * 3 and [g.runs for g in summarize(pooled)] == [3]
    # one version of the file in the folder: no mark at all (the paper's runs keep their variants)
    assert [r.variant for r in load_dataset(sorted(logs.glob("s[12].mcap"))).runs] == [CAP, CAP]


def test_a_run_whose_scenario_cannot_be_rebuilt_names_its_size_and_cap(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A log whose scenario this version refuses (an older schema) has no file size and cap to compare with:
    its variant names both, so runs of 3 and 10 robots are never pooled, nor taken for the file's base runs."""
    from pvfh_swarm.analysis import reading
    from pvfh_swarm.config.fields import ConfigError

    logs = tmp_path / "runs"
    for name, scenario, robots in (("a", "sim1", None), ("b", "sim2", 3), ("c", "sim2", None)):
        config = RunConfig.from_scenario(scenario, run_id=name, policy="stress", seed=1, max_steps=30, robots=robots)
        assert run(config, InProc(), logs).log is not None
    rebuilt = {r.run_id: r.variant for r in load_dataset(sorted(logs.glob("*.mcap"))).runs}
    assert rebuilt == {"a": "max_steps=30", "b": "robots=3,max_steps=30", "c": "max_steps=30"}

    def refused(*args: object, **kwargs: object) -> None:
        raise ConfigError("a field this version does not know")

    monkeypatch.setattr(reading, "scenario_of", refused)
    runs = load_dataset(sorted(logs.glob("*.mcap"))).runs
    assert {r.run_id: r.variant for r in runs} == {
        "a": "robots=1,max_steps=30", "b": "robots=3,max_steps=30", "c": "robots=10,max_steps=30"}  # fmt: skip
    assert sorted((s.scenario, s.variant, s.runs) for s in summarize(runs)) == [
        ("sim1", "robots=1,max_steps=30", 1), ("sim2", "robots=10,max_steps=30", 1),
        ("sim2", "robots=3,max_steps=30", 1)]  # fmt: skip
