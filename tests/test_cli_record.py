"""What `pvfh-orchestrate` plumbs into each run, read back from the logs it writes, in process.

The command (`commands.run` of its typer app, as its console script runs it) with
``--inproc``: every flag that defines a run must reach the run record each log holds
(`read_run_log`), run k of ``--runs`` has seed + k and an id and log of its own, and
the lines it prints say what it did. Each run is a few steps of three robots, so the
whole file takes a few seconds: it is the fast check of the CLI's plumbing that the
distributed tests of `test_cli_plumbing.py` make over real processes.
"""

from __future__ import annotations

import calendar
import json
import re
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import typer.main

from pvfh_swarm import commands
from pvfh_swarm.config.faults import KillPlan
from pvfh_swarm.config.record import DEFAULT_STEP_DEADLINE_S
from pvfh_swarm.orchestrator import plan
from pvfh_swarm.orchestrator.cli import app
from pvfh_swarm.orchestrator.log.format import read_run_log
from pvfh_swarm.protocol.transports.zenoh_bus import free_tcp_port

ROOT = Path(__file__).resolve().parents[1]

QUICK = ["--inproc", "--robots", "3", "--max-steps", "4", "--no-progress"]


def orchestrate(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Exit code, stdout and stderr of `pvfh-orchestrate argv`, run in this process."""
    with pytest.raises(SystemExit) as info:
        commands.run(app, "pvfh-orchestrate", argv)
    captured = capsys.readouterr()
    code = info.value.code
    return (code if isinstance(code, int) else 1), captured.out, captured.err


def rows(out: str) -> list[dict[str, Any]]:
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def test_every_flag_that_defines_a_run_lands_in_its_record(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = [*QUICK, "--out", str(tmp_path), "--run-id", "rec", "--json", "--policy", "vfh", "--seed", "9"]
    argv += ["--step-deadline", "0.35", "--step-period", "0.01", "--set", "pvfh.sectors=16", "--set", "vfh.window_m=2"]
    argv += ["--kill", "1@2", "--chaos", "0.1", "--respawn", "--scenario", "sec3"]
    code, out, err = orchestrate(argv, capsys)
    assert code == 0, err
    config = read_run_log(tmp_path / "rec.mcap").config
    assert (config.run_id, config.scenario, config.policy, config.seed) == ("rec", "sec3", "vfh", 9)
    assert (config.robots, config.max_steps, config.step_deadline_s, config.step_period_s) == (3, 4, 0.35, 0.01)
    assert config.override_texts == ("pvfh.sectors=16", "vfh.window_m=2.0")  # a float field: written as one
    assert (config.faults.kills, config.faults.chaos_rate, config.faults.respawn) == ((KillPlan(1, 2),), 0.1, True)
    (row,) = rows(out)
    assert (row["run_id"], row["seed"], row["log"]) == ("rec", 9, str(tmp_path / "rec.mcap"))


def test_without_flags_a_run_has_the_commands_defaults(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "made" / "for" / "it"  # --out is made with its parents
    code, _, err = orchestrate([*QUICK, "--out", str(out), "--run-id", "plain"], capsys)
    assert code == 0, err
    config = read_run_log(out / "plain.mcap").config
    assert (config.scenario, config.policy, config.seed, config.overrides) == ("sim2", "pvfh", 1, ())
    assert (config.step_deadline_s, config.step_period_s) == (DEFAULT_STEP_DEADLINE_S, 0.0)
    assert (config.faults.kills, config.faults.chaos_rate, config.faults.respawn) == ((), 0.0, False)


def test_runs_k_has_seed_plus_k_and_a_log_of_its_own(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = orchestrate(
        [*QUICK, "--out", str(tmp_path), "--runs", "3", "--seed", "5", "--run-id", "t", "--json"], capsys
    )
    assert code == 0, err
    assert [(r["run_id"], r["seed"]) for r in rows(out)] == [("t-0", 5), ("t-1", 6), ("t-2", 7)]
    for k in range(3):
        config = read_run_log(tmp_path / f"t-{k}.mcap").config
        assert (config.run_id, config.seed) == (f"t-{k}", 5 + k)


def test_a_run_id_made_by_the_command_names_scenario_policy_seed_and_the_time_it_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """scenario-policy-s<seed>-<UTC time to the millisecond>: run k's time is after run k - 1 ended (its last
    logged message) and before its own first message, so it is the time run k started, not another."""
    before_ns = time.time_ns()
    code, out, err = orchestrate([*QUICK, "--out", str(tmp_path), "--runs", "3", "--seed", "5", "--json"], capsys)
    assert code == 0, err
    made = [r["run_id"] for r in rows(out)]
    assert [rid.rsplit("-", 1)[0] for rid in made] == ["sim2-pvfh-s5", "sim2-pvfh-s6", "sim2-pvfh-s7"]
    after_ns = before_ns
    for rid in made:
        stamp = rid.rsplit("-", 1)[1]  # %Y%m%dT%H%M%S and three digits of milliseconds
        assert re.fullmatch(r"\d{8}T\d{6}\d{3}", stamp), stamp
        at_ms = calendar.timegm(time.strptime(stamp[:15], "%Y%m%dT%H%M%S")) * 1000 + int(stamp[15:])
        log = read_run_log(tmp_path / f"{rid}.mcap")
        assert log.config.run_id == rid
        first_ns, last_ns = log.messages[0].log_time_ns, log.messages[-1].log_time_ns
        assert after_ns // 1_000_000 <= at_ms <= first_ns // 1_000_000, (after_ns, stamp, first_ns)
        after_ns = last_ns


ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
ERASED = "\x1b[1A\x1b[2K"
"""What a transient rich bar writes when it stops: the cursor up a line, the line cleared."""


def test_the_progress_bar_goes_to_stderr_on_a_terminal_and_is_taken_back(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """On by default: stderr a terminal (FORCE_COLOR makes rich treat it as one), a bar per run from step 0 at
    coverage 0 to the last step at the run's coverage, erased when the run ends; stdout keeps only the results."""
    monkeypatch.setenv("FORCE_COLOR", "1")
    argv = ["--inproc", "--robots", "3", "--max-steps", "4", "--out", str(tmp_path), "--runs", "2", "--run-id", "bar"]
    code, out, err = orchestrate([*argv, "--json"], capsys)
    assert code == 0, err
    results = rows(out)
    assert len(results) == len(out.splitlines()) == 2, out  # nothing but the results on stdout
    lines = [ln.strip() for ln in ANSI.sub("", err).splitlines() if ln.strip()]
    for k, row in enumerate(results):
        bar = [ln for ln in lines if ln.startswith(f"bar-{k} ")]
        assert bar and re.search(r" step 0/4 coverage 0\.000 ", bar[0]), lines
        assert f" step 4/4 coverage {row['final_coverage']:.3f} " in bar[-1], lines
    assert err.count(ERASED) == 2, repr(err)
    # --no-progress: no bar, even on a terminal
    code, _, err = orchestrate([*argv[:-1], "plain", "--no-progress"], capsys)
    assert code == 0 and "step" not in ANSI.sub("", err), err


def test_no_progress_bar_when_stderr_is_no_terminal(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = orchestrate(["--inproc", "--robots", "3", "--max-steps", "4", "--out", str(tmp_path)], capsys)
    assert code == 0 and err == "", err


def readme_flag_table() -> dict[str, str]:
    """The README's table of `pvfh-orchestrate`'s flags: each flag's default, as written."""
    text = (ROOT / "README.md").read_text()
    table = text[text.index("`pvfh-orchestrate`'s:") :].split("\n\n")[1]
    found = re.findall(r"^\| `(--[a-z-]+)[^|]*\|([^|]*)\|", table, re.M)
    return {flag: default.strip() for flag, default in found}


def test_the_readme_lists_every_flag_with_the_default_the_command_has() -> None:
    """The README says "`--help` on each lists every flag" and gives pvfh-orchestrate's in a table: every option
    of the command is a row, and where the row gives an `off`/`on`, a number or a name, it is the default."""
    table = readme_flag_table()
    options = typer.main.get_command(app).params
    assert sorted(p.opts[0] for p in options) == sorted(table)
    for p in options:
        written = table[p.opts[0]]
        if isinstance(p.default, bool):
            assert written.split(" ")[0] == ("on" if p.default else "off") or p.name == "version", (p.name, written)
        elif isinstance(p.default, int | float):
            assert float(written.split(" ")[0]) == p.default, (p.name, written)
        elif p.default is not None:
            assert written.strip("`").rstrip("/") == str(p.default), (p.name, written)


def test_a_note_then_an_out_that_cannot_be_made_exits_2_with_nothing_started(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every note of the plan goes out first (here: --secure turned on off loopback), then the --out folder is
    made, last; one it cannot make is one error line naming it and the OS's reason, exit 2."""
    listen = f"tcp/0.0.0.0:{free_tcp_port()}"
    code, out, err = orchestrate(["--listen", listen, "--max-steps", "2", "--out", "/proc/pvfh-runs"], capsys)
    assert (code, out) == (2, ""), err
    assert err.splitlines() == [
        f"note: --listen {listen} is not loopback: --secure is on (give --insecure to turn it off)",
        "error: --out /proc/pvfh-runs: No such file or directory",
    ]


def test_a_dangling_symlink_in_the_logs_place_is_refused_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`late.mcap` pointing nowhere is a name taken all the same: refused with --out's check, exit 2."""
    (tmp_path / "late.mcap").symlink_to(tmp_path / "nowhere")
    code, out, err = orchestrate(
        ["--inproc", "--robots", "3", "--max-steps", "4", "--out", str(tmp_path), "--run-id", "late"], capsys
    )
    assert (code, out) == (2, ""), err
    assert err == f"error: --run-id late: {tmp_path / 'late.mcap'} exists (give --overwrite to replace it)\n"
    assert (tmp_path / "late.mcap").is_symlink() and sorted(p.name for p in tmp_path.iterdir()) == ["late.mcap"]


def test_a_log_that_appears_after_the_check_fails_its_run_not_the_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The log is created exclusively when the run starts: a name taken after `--out` was checked (here by
    another process, between the check and the run) is that run's FAILED line, "not started", exit 1."""
    checked = plan.check_out

    def check_then_taken(out: Path, run_ids: list[str], overwrite: bool) -> None:
        checked(out, run_ids, overwrite)
        (tmp_path / "late.mcap").write_bytes(b"another run's")

    monkeypatch.setattr(plan, "check_out", check_then_taken)
    code, out, err = orchestrate(
        ["--inproc", "--robots", "3", "--max-steps", "4", "--out", str(tmp_path), "--run-id", "late"], capsys
    )
    assert code == 1 and "Traceback" not in err, err
    assert out.splitlines() == [
        f"late: FAILED (not started: {tmp_path / 'late.mcap'} exists (a run of id late was logged here)) after 0 steps"
        "  [log None]"
    ]


def test_with_no_flags_the_command_plans_the_default_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """No arguments is a run (sim2, distributed, into ./runs), not the help: here refused, as ./runs is a file."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").write_text("not a folder")
    code, out, err = orchestrate([], capsys)
    assert (code, out, err) == (2, "", "error: --out runs: runs is not a folder\n")


def test_with_view_a_run_waits_up_to_view_wait_for_a_client(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--view: the run starts once a Foxglove client subscribes, or when --view-wait seconds are up (0: at once)."""
    pytest.importorskip("foxglove", reason="the live view needs the 'view' extra")
    argv = ["--inproc", "--robots", "3", "--max-steps", "3", "--out", str(tmp_path), "--no-progress"]

    def started_after_s(run_id: str, t0_ns: int) -> float:
        return (read_run_log(tmp_path / f"{run_id}.mcap").messages[0].log_time_ns - t0_ns) / 1e9

    t0 = time.time_ns()
    code, _, err = orchestrate([*argv, "--run-id", "alone", "--view", "0", "--view-wait", "0.5"], capsys)
    assert code == 0, err
    assert "waiting up to 0.5 s for a Foxglove client (--view-wait)" in err.splitlines(), err
    assert started_after_s("alone", t0) >= 0.5
    code, _, err = orchestrate([*argv, "--run-id", "at-once", "--view", "0", "--view-wait", "0"], capsys)
    assert code == 0 and "Foxglove live view: " in err and "waiting" not in err, err

    from _foxglove_client import FoxgloveClient

    port, seen, subscribed_ns = free_tcp_port(), threading.Event(), [0]

    def client() -> None:  # connects as soon as the view listens, subscribes to a channel, leaves at its first frame
        deadline = time.monotonic() + 60
        viewer = None
        while viewer is None and time.monotonic() < deadline:
            try:
                viewer = FoxgloveClient.open(f"ws://127.0.0.1:{port}")
            except Exception:  # not listening yet (refused), or listening but not yet serving (handshake)
                time.sleep(0.05)
        if viewer is None:
            return
        try:
            viewer.wait_for(lambda: len(viewer.channels) > 0, 60)
            subscribed_ns[0] = time.time_ns()
            viewer.subscribe([next(iter(viewer.channels.values()))["topic"]])  # one channel is a client too
            seen.set()
            viewer.wait_for(lambda: bool(viewer.messages), 10)
        finally:
            viewer.close()

    # The run starts on the subscription: not before the client sent it, and (120 s) well before the wait
    # is up, however long a loaded machine takes to connect (a soak's once took over 15 s). inf: until a
    # client comes (it was an OverflowError from the lock's timeout).
    for wait in ("120", "inf"):
        seen.clear()
        thread = threading.Thread(target=client, daemon=True)
        thread.start()
        t0 = time.time_ns()
        code, _, err = orchestrate(
            [*argv, "--run-id", f"watched-{wait}", "--view", str(port), "--view-wait", wait], capsys
        )
        thread.join(60)
        assert code == 0 and seen.is_set(), err
        started = started_after_s(f"watched-{wait}", t0)
        assert (subscribed_ns[0] - t0) / 1e9 <= started < 100, (subscribed_ns[0] - t0) / 1e9
    assert "waiting for a Foxglove client, for as long as it takes (--view-wait inf)" in err.splitlines(), err


def test_a_bare_view_is_port_8765_as_the_readme_says_and_only_before_a_double_dash() -> None:
    """typer has no optional values: `main` gives a bare --view (at the end, or before a flag) the README's port."""
    from pvfh_swarm.orchestrator.cli import optional_port

    assert "(bare `--view`: port 8765)" in (ROOT / "README.md").read_text()
    assert optional_port(["--view"]) == ["--view=8765"]
    assert optional_port(["--view", "--json"]) == ["--view=8765", "--json"]
    assert optional_port(["--view", "9000", "--json"]) == ["--view", "9000", "--json"]
    assert optional_port(["--run-id", "", "--json", "--view", "--inproc"]) == [
        "--run-id", "", "--json", "--view=8765", "--inproc"
    ]  # fmt: skip
    assert optional_port(["--robots", "3", "--", "--view"]) == ["--robots", "3", "--", "--view"]  # after --: not a flag
