"""Mixed swarms: a policy per group of robots, from `--policy-map` or the scenario's `[[groups]]`.

Robots do not touch each other (radius 0) and each draws from its own stream, so a
robot of a mixed run must move exactly as the same robot of a run of its group's
policy (with its group's overrides): that is what these tests hold, in process and
over Zenoh, with built-ins and the example plugin in one swarm.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pvfh_swarm import commands
from pvfh_swarm.analysis.cli import analyze
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.groups import Group, ids_text, parse_ids, parse_policy_map
from pvfh_swarm.config.loader import read_scenario_text
from pvfh_swarm.config.record import RunConfig, decode_json, decode_msgpack
from pvfh_swarm.orchestrator import runner
from pvfh_swarm.orchestrator.cli import app
from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.orchestrator.runner import InProc, Zenoh
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.codec import decode
from pvfh_swarm.protocol.messages import Feedback

pytestmark = [pytest.mark.usefixtures("no_leftover_processes"), pytest.mark.timeout(240)]

MAP = "0-3=pvfh,4-6=stress"


def feedback(path: Path) -> dict[int, list[Feedback]]:
    """Per robot, the distinct feedback sequence of a log (a repeat of the last one is dropped)."""
    log = read_log(path)
    assert not log.truncated, log.error
    run = path.stem
    out: dict[int, list[Feedback]] = defaultdict(list)
    for rec in log.messages:
        if not rec.topic.endswith("/contact"):
            continue
        msg = decode(rec.payload)
        if isinstance(msg, Feedback) and rec.topic == keys.contact(run, msg.robot):
            seq = out[msg.robot]
            if not seq or seq[-1] != msg:
                seq.append(msg)
    return dict(out)


def same_moves(a: list[Feedback], b: list[Feedback]) -> bool:
    """Whether two robots' feedback agrees over the steps both runs ran."""
    n = min(len(a), len(b))
    return n > 1 and a[:n] == b[:n]


def test_a_policy_map_is_groups_that_round_trip_in_the_record(make_config: Callable[..., RunConfig]) -> None:
    assert parse_ids("0-4,7", "x") == (0, 1, 2, 3, 4, 7) == parse_ids([7, 0, 1, 2, 3, 4], "x")
    assert ids_text((0, 1, 2, 3, 4, 7, 9, 10)) == "0-4,7,9-10"
    assert parse_policy_map("0-2=pvfh,3-5=stress,6=pvfh") == (
        Group("pvfh", (0, 1, 2, 6), "pvfh"),
        Group("stress", (3, 4, 5), "stress"),
    )
    config = make_config("sec3", policy_map=MAP)
    assert config.policy == MAP
    assert [config.policy_of(r) for r in range(7)] == ["pvfh"] * 4 + ["stress"] * 3
    assert config.group_names() == ["pvfh"] * 4 + ["stress"] * 3
    assert decode_json(config.to_json()) == config == decode_msgpack(config.to_msgpack())
    # a record whose groups leave a robot out is not a record
    with pytest.raises(ConfigError, match="robot 6 in no group"):
        decode_json(config.to_json().replace(b"[4,5,6]", b"[4,5]"))


def test_one_policy_is_the_record_it_always_was(make_config: Callable[..., RunConfig]) -> None:
    """No groups: the record (what the log holds) has no trace of them; a map of one policy is that policy."""
    plain = make_config("sec3")
    assert b"groups" not in plain.to_json() and plain.mix == ()
    assert make_config("sec3", policy_map="0-6=stress") == make_config("sec3", policy="stress")
    assert make_config("sec3", policy="pvfh") == plain


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--policy-map", "0-3=pvfh"], "robots 4-6 in no group"),
        (["--policy-map", "0-3=pvfh,3-6=stress"], "robot 3 is in groups"),
        (["--policy-map", "0-3=pvfh,4-9=stress"], "has robot 7"),
        (["--policy-map", "0-3=pvfh,4-6=astar"], "'astar'"),
        (["--policy-map", "0-3,4-6=pvfh"], "--policy-map"),
        (["--policy-map", "3-1=pvfh"], "backwards"),
        (["--policy-map", MAP, "--policy", "vfh"], "--policy and --policy-map"),
    ],
)
def test_bad_policy_maps_exit_2_naming_what_is_wrong(
    args: list[str], named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs"
    with pytest.raises(SystemExit) as info:
        commands.run(app, "pvfh-orchestrate", ["--scenario", "sec3", "--out", str(out), "--inproc", *args])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert info.value.code == 2 and len(lines) == 1 and lines[0].startswith("error:") and named in lines[0], err
    assert not out.exists()


def test_a_scenario_groups_unknown_policy_is_refused_naming_the_group_and_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "mixed.toml"
    text = (Path(__file__).resolve().parents[1] / "config" / "scenarios" / "sec3.toml").read_text()
    groups = '[[groups]]\nids = "0-3"\npolicy = "pvfh"\n\n[[groups]]\nids = "4-6"\npolicy = "astar"\n'
    scenario.write_text(f"{text}\n{groups}")
    out = tmp_path / "runs"
    with pytest.raises(SystemExit) as info:
        commands.run(app, "pvfh-orchestrate", ["--scenario", str(scenario), "--out", str(out), "--inproc"])
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert info.value.code == 2 and len(lines) == 1, lines
    assert "mixed.toml: groups[1] (robots 4-6) policy 'astar': expected one of" in lines[0], lines
    assert not out.exists()


def test_each_robot_of_a_mixed_run_moves_as_in_a_run_of_its_policy(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`pvfh-orchestrate --inproc --policy-map`: the result line names the map, the log every robot's policy,
    and the analyser splits the groups (a ``group`` column, a groups table)."""
    out = tmp_path / "runs"
    argv = ["--scenario", "sec3", "--max-steps", "60", "--out", str(out), "--inproc", "--no-progress"]
    for run_id, extra in (("mix", ["--policy-map", MAP]), ("pvfh", []), ("stress", ["--policy", "stress"])):
        with pytest.raises(SystemExit) as info:
            commands.run(app, "pvfh-orchestrate", [*argv, "--run-id", run_id, *extra])
        assert info.value.code in (0, 1)
    lines = capsys.readouterr().out.splitlines()
    assert f"policies {MAP};" in lines[0] and "policies" not in lines[1] + lines[2], lines
    mix, pvfh, stress = (feedback(out / f"{r}.mcap") for r in ("mix", "pvfh", "stress"))
    assert sorted(mix) == list(range(7))
    for robot in range(7):
        assert same_moves(mix[robot], (pvfh if robot < 4 else stress)[robot]), robot
    assert not all(same_moves(pvfh[r], stress[r]) for r in range(4, 7))  # the policies differ here: a real test

    result = analyze([out], tmp_path / "an", figures=False, parquet=True)
    row = next(r for r in result.dataset.runs if r.run_id == "mix")
    assert row.policy == MAP and [g.name for g in row.groups] == ["pvfh", "stress"]
    steps = pq.read_table(tmp_path / "an" / "steps.parquet").to_pylist()
    by_run = {r.run_id: r.run for r in result.dataset.runs}
    assert {(s["robot"], s["group"]) for s in steps if s["run"] == by_run["mix"]} == {
        (r, "pvfh" if r < 4 else "stress") for r in range(7)
    }
    assert {s["group"] for s in steps if s["run"] == by_run["stress"]} == {"stress"}
    runs = {r["run_id"]: r for r in pq.read_table(tmp_path / "an" / "runs.parquet").to_pylist()}
    assert [(g["group"], g["ids"]) for g in runs["mix"]["groups"]] == [("pvfh", [0, 1, 2, 3]), ("stress", [4, 5, 6])]
    assert runs["pvfh"]["groups"] == []
    groups_md = (tmp_path / "an" / "groups.md").read_text()
    assert f"| sec3 | {MAP} | max_steps=60 | pvfh | pvfh | 1 |" in groups_md
    assert f"| sec3 | {MAP} | max_steps=60 | stress | stress | 1 |" in groups_md


GROUPS = """
[[groups]]
ids = "0-3"
policy = "wallfollow"

[groups.wallfollow]
wall = "left"

[[groups]]
name = "wide"
ids = [4, 5, 6]
policy = "pvfh"

[groups.walk]
sigma_r_m = 6.0
"""


def mixed_scenario(tmp_path: Path) -> Path:
    """sec3 with two groups: the example plugin (its own table) and p-VFH with a wider walk."""
    text, _ = read_scenario_text("sec3")
    path = tmp_path / "mixed.toml"
    path.write_text(text + GROUPS)
    return path


def test_scenario_groups_bring_their_overrides_and_mix_a_plugin_with_a_built_in(
    tmp_path: Path, make_config: Callable[..., RunConfig]
) -> None:
    scenario = mixed_scenario(tmp_path)
    config = make_config(scenario, max_steps=60, run_id="mixed")
    assert config.policy == "0-3=wallfollow,4-6=wide(pvfh)"
    assert [g.overrides[0].text for g in config.mix] == ["wallfollow.wall=left", "walk.sigma_r_m=6.0"]
    runner.run(config, InProc(), tmp_path / "mixed.mcap")
    wall = make_config("sec3", policy="wallfollow", overrides=["wallfollow.wall=left"], max_steps=60, run_id="w")
    wide = make_config("sec3", overrides=["walk.sigma_r_m=6.0"], max_steps=60, run_id="p")
    plain = make_config("sec3", max_steps=60, run_id="q")
    for c in (wall, wide, plain):
        runner.run(c, InProc(), tmp_path / f"{c.run_id}.mcap")
    got, w, p, q = (feedback(tmp_path / f"{n}.mcap") for n in ("mixed", "w", "p", "q"))
    for robot in range(7):
        assert same_moves(got[robot], (w if robot < 4 else p)[robot]), robot
    assert not all(same_moves(p[r], q[r]) for r in range(4, 7))  # the group's override changed its robots
    # --policy (or --policy-map) beats the file's groups
    assert make_config(scenario, policy="vfh").mix == ()
    bad = tmp_path / "bad.toml"
    bad.write_text(read_scenario_text("sec3")[0] + GROUPS.replace("[groups.wallfollow]", "[groups.bogus]"))
    with pytest.raises(ConfigError, match=r"groups\[0\]\.bogus"):
        make_config(bad)


def test_a_mixed_run_over_zenoh_is_the_in_process_run(tmp_path: Path, make_config: Callable[..., RunConfig]) -> None:
    """Real world and agent processes: each agent builds its group's brain from the record in RunInfo."""
    config = make_config(mixed_scenario(tmp_path), max_steps=30, run_id="mz")
    ra = runner.run(config, InProc(), tmp_path / "a" / "mz.mcap")
    rb = runner.run(config, Zenoh(), tmp_path / "b" / "mz.mcap")
    assert rb.failed is None and rb.missed_deadlines == 0
    assert (ra.policy, ra.steps_run, ra.robot_steps, ra.final_coverage) == (
        rb.policy,
        rb.steps_run,
        rb.robot_steps,
        rb.final_coverage,
    )
    assert feedback(tmp_path / "a" / "mz.mcap") == feedback(tmp_path / "b" / "mz.mcap")


def test_the_readme_mixed_swarm_runs_over_zenoh_and_the_analyser_reports_the_groups_apart(tmp_path: Path) -> None:
    """The README's ``pvfh-orchestrate --robots 10 --policy-map 0-4=pvfh,5-9=stress``, its processes real."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    command = "pvfh-orchestrate --robots 10 --policy-map 0-4=pvfh,5-9=stress"
    assert command in readme
    bin_dir = Path(sys.executable).parent
    argv = [str(bin_dir / "pvfh-orchestrate"), *command.split()[1:], "--max-steps", "15", "--out", str(tmp_path)]
    done = subprocess.run([*argv, "--run-id", "readme-mix"], capture_output=True, text=True, timeout=200)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "readme-mix: " in done.stdout and "policies 0-4=pvfh,5-9=stress;" in done.stdout, done.stdout
    log_text = (tmp_path / "readme-mix.log").read_text()
    assert all(
        f"[agent {i}] joined run readme-mix with policy {'pvfh' if i < 5 else 'stress'}" in log_text for i in range(10)
    )
    an = subprocess.run(
        [str(bin_dir / "pvfh-analyze"), str(tmp_path), "--out", str(tmp_path / "an"), "--no-figures"],
        capture_output=True,
        text=True,
        timeout=200,
    )
    assert an.returncode == 0, an.stderr[-3000:]
    for group in ("pvfh", "stress"):
        assert f"| sim2 | 0-4=pvfh,5-9=stress | max_steps=15 | {group} | {group} | 1 | - | - |" in an.stdout, an.stdout


@pytest.mark.parametrize("module", ["pvfh_swarm.orchestrator.cli", "pvfh_swarm.world.cli"])
def test_the_help_names_the_scenario_groups_table(module: str) -> None:
    # rich read "[groups]" as markup and printed "the scenario's []"
    env = {**os.environ, "COLUMNS": "300"}
    done = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0 and "or the scenario's [[groups]])" in done.stdout, done.stdout


def test_one_mix_written_in_two_orders_is_one_run(tmp_path: Path, make_config: Callable[..., RunConfig]) -> None:
    """--policy-map and [[groups]] tables are taken by their lowest robot id: the order they are written in
    is not the run's, so both orders give one label, one record and one digest (a repeat, counted once)."""
    from pvfh_swarm.orchestrator.log.format import run_digest

    a = make_config("sec3", policy_map="0-1=pvfh,2-6=stress", run_id="a")
    b = make_config("sec3", policy_map="2-6=stress,0-1=pvfh", run_id="a")
    assert a.policy == b.policy == "0-1=pvfh,2-6=stress" and a == b
    assert run_digest(a, "v") == run_digest(b, "v")
    text, _ = read_scenario_text("sec3")
    first, second = GROUPS.split("\n[[groups]]\nname")
    swapped = tmp_path / "swapped.toml"
    swapped.write_text(text + "\n[[groups]]\nname" + second + first)
    label = "0-3=wallfollow,4-6=wide(pvfh)"
    assert make_config(swapped).policy == make_config(mixed_scenario(tmp_path)).policy == label


def test_a_group_table_of_a_policy_the_group_does_not_run_is_refused(tmp_path: Path) -> None:
    text, _ = read_scenario_text("sec3")
    bad = tmp_path / "foreign.toml"
    bad.write_text(text + GROUPS.replace("[groups.walk]\nsigma_r_m = 6.0", "[groups.stress]\na = 0.9"))
    with pytest.raises(ConfigError, match=r"groups\[1\]\.stress: the group runs 'pvfh'; it may set \[walk\] and its"):
        RunConfig.from_scenario(bad)


def test_a_sweep_of_a_mixed_scenario_is_refused_before_anything_runs(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from pvfh_swarm.experiments.cli import app as experiment

    text, _ = read_scenario_text("sec3")
    mixed = tmp_path / "mixed.toml"
    mixed.write_text(text + GROUPS.replace("wallfollow", "stress").replace('wall = "left"', "a = 0.9"))
    spec = tmp_path / "s.toml"
    spec.write_text(f'name = "m"\nruns = 1\ninproc = true\nscenarios = ["{mixed}"]\npolicies = ["pvfh"]\n')
    done = CliRunner().invoke(experiment, ["sweep", str(spec), "--out", str(tmp_path / "out")])
    assert done.exit_code == 2 and "has [[groups]] (a mixed swarm)" in done.stderr.strip(), done.output
    assert len(done.stderr.strip().splitlines()) == 1 and not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ['""', '"a|b"', '"x\\ny"'])
def test_a_group_name_that_would_break_the_groups_table_is_refused(tmp_path: Path, name: str) -> None:
    text, _ = read_scenario_text("sec3")
    bad = tmp_path / "named.toml"
    bad.write_text(text + GROUPS.replace('name = "wide"', f"name = {name}"))
    with pytest.raises(ConfigError, match=r"groups\[1\]\.name: expected a name of printable characters"):
        RunConfig.from_scenario(bad)


def test_a_run_of_one_policy_checks_its_groups_without_a_pass_over_its_robots() -> None:
    """Every robot decodes the run record at its join: its group check must not scan the swarm (4,096
    robots each scanning 4,096 was a quadratic join). 10**15 robots: done at once, or a scan that never ends."""
    code = "from pvfh_swarm.config.groups import check_groups; check_groups((), 10**15); print('ok')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False)
    assert (done.returncode, done.stdout.strip()) == (0, "ok"), done.stderr[-2000:]


def test_the_agents_of_a_mixed_run_share_one_record(make_config: Callable[..., RunConfig]) -> None:
    """A mixed record names every robot: each of n agents decoding its own copy held n * n ids
    (866 MB at 4,096 robots in one process). One payload's bytes decode to one record."""
    config = make_config("sim2", robots=200, policy_map="0-99=pvfh,100-199=stress")
    payload = config.to_msgpack()
    first = decode_msgpack(payload)
    assert first == config and decode_msgpack(bytes(bytearray(payload))) is first  # equal bytes, not the same object
    assert [config.policy_of(r) for r in range(200)] == ["pvfh"] * 100 + ["stress"] * 100
    assert config.group_of(200) is None and config.group_of(-1) is None


def test_a_record_whose_group_ids_do_not_ascend_is_refused() -> None:
    """A group's robot is found by a binary search of its ids: a record listing them out of order
    (hand-written, or forged) would give robots another group's policy, so it is refused."""
    config = RunConfig.from_scenario("sec3", robots=7, policy_map=MAP)
    text = config.to_json().replace(b"[0,1,2,3]", b"[0,2,1,3]")
    assert text != config.to_json()
    with pytest.raises(ConfigError, match=r"group 'pvfh' lists robot 1 after robot 2 \(ids ascend\)"):
        decode_json(text)
