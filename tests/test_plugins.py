"""Policy plugins: found by name, run everywhere a built-in runs, refused with exit 2 when broken.

The example plugin (examples/policy-plugin, policy `wallfollow`, package
`pvfh-wallfollow`) is installed in the test environment by conftest.py. The
broken ones are real distributions too, built from source here and installed
with pip into a folder of their own that only the failing commands see (on
their PYTHONPATH), so no other test ever meets them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import textwrap
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import pytest
from test_distributed import events, trajectories

from pvfh_swarm.agent.policies import check_builds, make_policy, policy_class
from pvfh_swarm.agent.walk import MetropolisWalk
from pvfh_swarm.analysis.reading import read_run
from pvfh_swarm.config.fields import ConfigError
from pvfh_swarm.config.loader import load_scenario, parse_scenario
from pvfh_swarm.config.policies import (
    ENTRY_POINT_GROUP,
    NoConfig,
    PluginEntry,
    PluginError,
    check_plugin,
    check_policy_name,
    installed_plugins,
    load_plugin,
    policy_config,
)
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator import runner
from pvfh_swarm.orchestrator.runner import InProc, Zenoh
from pvfh_swarm.policy import Contact, Move, PolicyBase, RandomStream, Range, RobotState
from pvfh_swarm.protocol import keys
from pvfh_swarm.protocol.messages import Answer, Feedback
from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, free_tcp_port, zenoh_config

EXAMPLE = PluginEntry("wallfollow", "pvfh-wallfollow", "pvfh_wallfollow:WallFollower")
BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]


def command(tool: str, *args: str) -> list[str]:
    exe = BIN / tool
    assert exe.is_file(), f"{tool} is not installed beside {sys.executable}"
    return [str(exe), *args]


def run(argv: list[str], env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    wide = {**os.environ, "COLUMNS": "400", **(env or {})}  # rich wraps at 80 columns when not on a terminal
    return subprocess.run(argv, capture_output=True, text=True, timeout=120, env=wide, check=False)


# ------------------------------------------------------------------ found by name, cheaply


def test_the_example_is_an_installed_plugin_found_by_name() -> None:
    assert EXAMPLE in installed_plugins()
    plugin = load_plugin("wallfollow")
    assert (plugin.name, plugin.package, plugin.cls.__name__) == ("wallfollow", "pvfh-wallfollow", "WallFollower")
    assert policy_class("wallfollow") is plugin.cls
    assert check_policy_name("wallfollow") == "wallfollow"
    config = policy_config("wallfollow", {"wallfollow": {"follow_steps": 7, "wall": "left"}})
    assert (config.follow_steps, config.wall, config.step_m) == (7, "left", 0.5)
    policy = make_policy("wallfollow", {"wallfollow": {"follow_steps": 7}}, MetropolisWalk(load_scenario("sim2").walk))
    assert type(policy) is plugin.cls and policy.config.follow_steps == 7


def test_an_unknown_name_lists_the_builtins_and_the_plugins() -> None:
    with pytest.raises(
        ConfigError, match=r"--policy 'astar': expected one of none, .*pvfh, or an installed .*wallfollow"
    ):
        check_policy_name("astar")


def test_a_scenario_table_named_after_a_plugin_is_validated_and_others_still_refused() -> None:
    text = (Path(load_scenario("sim2").source)).read_text()
    scen = parse_scenario(text + "\n[wallfollow]\nfollow_steps = 2\n", "mine.toml")
    assert scen.policy_params["wallfollow"] == {"follow_steps": 2}
    with pytest.raises(ConfigError, match=r"mine\.toml, line \d+: field 'wallfollow\.step_m': .* pvfh-wallfollow"):
        parse_scenario(text + "\n[wallfollow]\nstep_m = -1.0\n", "mine.toml")
    with pytest.raises(ConfigError, match=r"field 'wallfolow': expected one of the known keys"):
        parse_scenario(text + "\n[wallfolow]\nstep_m = 1.0\n", "mine.toml")
    with pytest.raises(ConfigError, match=r"field 'wallfollow': expected a table"):
        parse_scenario(text, "mine.toml", ["wallfollow=3"])


def test_the_analyser_rebuilds_a_logged_scenario_whose_plugin_is_not_installed_here(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = load_scenario("sim2")
    text = Path(s.source).read_text() + "\n[wallfollow]\nfollow_steps = 2\n"
    runner.run(RunConfig.from_text(text, s.source, run_id="gone", max_steps=5), InProc(), tmp_path / "gone.mcap")
    monkeypatch.setattr("pvfh_swarm.config.policies.installed_plugins", lambda: ())  # read where it is not
    with pytest.raises(ConfigError, match=r"field 'wallfollow': expected one of the known keys"):
        parse_scenario(text, "logged.toml")  # where a run starts, still refused
    with pytest.raises(ConfigError, match=r"field 'gone_key'"):
        parse_scenario("gone_key = 1\n" + text, "logged.toml", foreign_tables=True)  # only tables are left out
    row, _, rebuilt = read_run(tmp_path / "gone.mcap")
    assert row.steps_run == 5 and row.failure is None
    assert rebuilt is not None and rebuilt.obstacles == s.obstacles and "wallfollow" not in rebuilt.policy_params


PROBE = textwrap.dedent(
    """
    import json, sys, time
    import pvfh_swarm.agent.cli
    from pvfh_swarm.agent.brain import RobotBrain
    from pvfh_swarm.config.policies import check_policy_name
    from pvfh_swarm.config.loader import load_scenario, with_robots
    from pvfh_swarm.protocol.messages import Feedback

    scenario = with_robots(load_scenario("sim2"), 2)
    check_policy_name("pvfh", scan=False)  # what pvfh-agent --policy pvfh does
    RobotBrain(1, "pvfh", scenario, 7).on_feedback(Feedback(1, 0, 1.0, 1.0, 0.0, 5.0, 5.0, True, None))
    builtin = sorted(m for m in sys.modules if m.startswith(("importlib.metadata", "pvfh_wallfollow")))
    t0 = time.perf_counter()
    check_policy_name("wallfollow", scan=False)
    RobotBrain(1, "wallfollow", scenario, 7).on_feedback(Feedback(1, 0, 1.0, 1.0, 0.0, 5.0, 5.0, True, None))
    print(json.dumps({"builtin": builtin, "plugin_ms": 1e3 * (time.perf_counter() - t0),
                      "plugin": "pvfh_wallfollow" in sys.modules}))
    """
)


def test_a_robot_with_a_builtin_reads_no_entry_points_and_one_with_a_plugin_loads_only_it() -> None:
    done = run([sys.executable, "-c", PROBE])
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout)
    assert out["builtin"] == [], f"a built-in robot loaded {out['builtin']}"
    assert out["plugin"] is True
    print(f"plugin lookup, load and first decision in a fresh robot process: {out['plugin_ms']:.1f} ms")


# ------------------------------------------------------------------ what a plugin class must be


@dataclass(frozen=True)
class _Speed:
    speed_m: Annotated[float, Range(gt=0.0, le=5.0)] = 1.0


def _keeps_config(self: PolicyBase, walk: MetropolisWalk, config: object) -> None:
    PolicyBase.__init__(self, walk)
    self.config = config  # type: ignore[attr-defined]


def _policy(name: str = "mine", config: object = _Speed, init: object = _keeps_config) -> type[PolicyBase]:
    """A policy class as a plugin might define it."""
    body = {"name": name, "Config": config, "__init__": init, "decide": lambda self, s, c, r: Move(0.0, 0.0)}
    return type("Mine", (PolicyBase,), body)


@dataclass
class _Unfrozen:
    speed_m: float = 1.0


@dataclass(frozen=True)
class _NoDefault:
    speed_m: float


@dataclass(frozen=True)
class _ListField:
    speeds: list[float] = dataclasses.field(default_factory=list)


@dataclass(frozen=True)
class _Untableable:
    speeds: list[float] = None  # type: ignore[assignment]


@dataclass(frozen=True)
class _OutOfRange:
    speed_m: Annotated[float, Range(gt=0.0)] = 0.0


def _raises(self: PolicyBase, walk: object, config: object) -> None:
    raise RuntimeError("needs a lidar")


def test_a_good_plugin_class_passes_with_its_config() -> None:
    plugin = check_plugin("mine", "my-package", _policy())
    assert (plugin.name, plugin.package, plugin.config) == ("mine", "my-package", _Speed)
    assert check_plugin("mine", "my-package", _policy(config=None)).config is NoConfig


@pytest.mark.parametrize(
    ("cls", "problem"),
    [
        (lambda walk, config: None, "is not a subclass of pvfh_swarm.policy.PolicyBase"),
        (_policy(name="other"), "sets name = 'other'; it must be the entry point's name"),
        (_policy(config=_Unfrozen), "its Config must be a frozen dataclass"),
        (_policy(config=dict), "its Config must be a frozen dataclass"),
        (_policy(config=_NoDefault), "Config field 'speed_m' needs a default"),
        (_policy(config=_ListField), "Config field 'speeds' needs a default"),
        (
            _policy(config=_Untableable),
            r"Config field 'speeds' has type list\[float\], which a scenario table",
        ),
        (_policy(config=_OutOfRange), "bad Config default: .*field 'mine.speed_m': expected a number > 0, got 0.0"),
    ],
)
def test_a_bad_plugin_class_is_refused_naming_the_plugin_and_package(cls: object, problem: str) -> None:
    with pytest.raises(PluginError, match=r"^policy plugin 'mine' \(package my-package\): .*" + problem):
        check_plugin("mine", "my-package", cls)


@pytest.mark.parametrize(
    ("init", "problem"),
    [
        (PolicyBase.__init__, r"cannot be built as .*Mine\(walk, config\): TypeError"),
        (_raises, r"cannot be built as .*Mine\(walk, config\): RuntimeError: needs a lidar"),
    ],
)
def test_a_plugin_that_cannot_be_built_is_refused_by_the_agent_layer(init: object, problem: str) -> None:
    plugin = check_plugin("mine", "my-package", _policy(init=init))  # the config layer cannot tell
    with pytest.raises(PluginError, match=r"^policy plugin 'mine' \(package my-package\): " + problem):
        check_builds(plugin)


def test_the_example_in_docs_plugins_is_a_valid_plugin() -> None:
    text = (Path(__file__).resolve().parents[1] / "docs" / "PLUGINS.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    namespace: dict[str, object] = {"__name__": "docs_example"}
    exec(compile(code, "docs/PLUGINS.md", "exec", dont_inherit=True), namespace)  # as its own module would run
    plugin = check_plugin("turn", "my-turn-policy", namespace["Turn"])
    policy = plugin.cls(MetropolisWalk(load_scenario("sim2").walk), plugin.config(side="right"))
    hit = Contact(x=1.0, y=1.1, bearing=1.5, d_star=0.02, nx=0.0, ny=-1.0)
    move = policy.decide(RobotState(0, 1, 1.0, 1.0, 0.0, 5.0, 5.0), hit, RandomStream.for_robot(1, 0))
    assert move.avoid and 0.0 <= move.heading_rad < 2 * math.pi


def _blocks(text: str, lang: str) -> list[str]:
    return [b.split("```", 1)[0] for b in text.split(f"```{lang}\n")[1:]]


@pytest.mark.timeout(300)
def test_the_package_in_docs_plugins_installs_and_runs_as_written(tmp_path: Path) -> None:
    """The doc's module and pyproject.toml, as written, in a folder: it builds, installs and runs by name.

    Before, the snippet had no version and no [build-system] ("`project` must contain ['version']").
    Installed into a folder of its own (`--target`), not this environment; the doc's `pip install -e`
    is checked for its folder.
    """
    text = (Path(__file__).resolve().parents[1] / "docs" / "PLUGINS.md").read_text()
    module = _blocks(text, "python")[0]
    pyproject = next(b for b in _blocks(text, "toml") if "[build-system]" in b)
    install, command = next(b for b in _blocks(text, "bash") if "my-turn-policy/" in b).strip().splitlines()
    assert install.split("#")[0].split() == ["pip", "install", "-e", "my-turn-policy/"]
    project = tmp_path / "my-turn-policy"
    project.mkdir()
    (project / "pyproject.toml").write_text(pyproject)
    (project / "my_turn_policy.py").write_text(module)
    site = tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(site)]
    done = subprocess.run([*pip, str(project)], capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    argv = command.split("#")[0].split()
    assert argv[0] == "pvfh-orchestrate"
    exe = Path(sys.executable).with_name("pvfh-orchestrate")
    argv = [
        str(exe) if exe.exists() else sys.executable,
        *([] if exe.exists() else ["-m", "pvfh_swarm.orchestrator.cli"]),
    ]
    argv += [*command.split("#")[0].split()[1:], "--json"]
    env = {**os.environ, "PYTHONPATH": str(site)}
    done = subprocess.run(argv, capture_output=True, text=True, timeout=240, cwd=tmp_path, env=env, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    row = json.loads(done.stdout.strip().splitlines()[-1])
    assert (
        row["policy"] == "turn" and row["failed"] is None and (tmp_path / row["log"]).is_file()
    )  # runs/ of its folder


# ------------------------------------------------------------------ runs everywhere a built-in runs


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(240)
def test_a_plugin_run_over_zenoh_equals_the_same_run_in_process(tmp_path: Path) -> None:
    """Message for message, as tests/test_distributed.py proves for the built-ins; its table travels in RunInfo."""
    overrides = ("wallfollow.follow_steps=4", "wallfollow.wall=left")
    a = RunConfig.from_scenario(
        "sim2", run_id="wfb", policy="wallfollow", seed=11, robots=4, max_steps=60, overrides=overrides
    )
    ra = runner.run(a, InProc(), tmp_path / "a.mcap")
    rb = runner.run(a, Zenoh(), tmp_path / "b.mcap")
    assert ra == rb
    assert rb.failed is None and rb.missed_deadlines == 0
    assert not [e for e in events(tmp_path / "b.mcap") if e.name == "deadline_missed"]
    assert (ra.steps, ra.steps_run, ra.success, ra.robot_steps) == (rb.steps, rb.steps_run, rb.success, rb.robot_steps)
    assert ra.final_coverage == rb.final_coverage
    ta, tb = trajectories(tmp_path / "a.mcap"), trajectories(tmp_path / "b.mcap")
    assert ta.keys() == tb.keys()
    for key in ta:
        dedup = [m for i, m in enumerate(tb[key]) if i == 0 or m != tb[key][i - 1]]  # at-least-once feedback
        assert ta[key] == dedup, key
    # the plugin really decided: 0.5 m avoidance steps, four per contact, are its signature
    commands = [m.command() for ms in ta.values() for m in ms if isinstance(m, Answer)]
    contacts = [m for ms in ta.values() for m in ms if isinstance(m, Feedback) and m.contact is not None]
    following = [c for c in commands if c.avoid]
    assert contacts and following and all(c.distance == 0.5 for c in following)
    assert len(contacts) < len(following) <= 4 * len(contacts)
    log_text = (tmp_path / "b.log").read_text()
    assert all(f"[agent {i}] joined run wfb with policy wallfollow" in log_text for i in range(4)), log_text[-2000:]


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(240)
def test_a_board_runs_the_plugin_by_name_beside_builtin_robots(tmp_path: Path) -> None:
    """`pvfh-agent --policy wallfollow` started by hand joins a p-VFH run as its last robot."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    spec = RunConfig.from_scenario("sim2", run_id="board", seed=11, robots=3, max_steps=15)
    argv = command("pvfh-agent", "--id", "2", "--policy", "wallfollow", "--connect", endpoint, "--run-id", "board")
    boards: list[subprocess.Popen[str]] = []

    def start_board() -> None:  # once the world's router is up, as a board would be started
        with ZenohBus(zenoh_config("client", connect=[endpoint], connect_timeout_ms=60_000)) as bus:
            world_up = threading.Event()
            bus.watch_tokens(keys.alive_world("board"), lambda _k: world_up.set(), lambda _k: None)
            if world_up.wait(60):
                boards.append(subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))

    starter = threading.Thread(target=start_board, daemon=True)
    starter.start()
    try:
        result = runner.run(spec, Zenoh(listen=endpoint, boards=1), tmp_path / "b.mcap")
        starter.join(30)
        assert boards, "the board's agent was never started"
        _, err = boards[0].communicate(timeout=60)  # it ends with the run (its exit code: test_distributed)
    finally:
        for board in boards:
            if board.poll() is None:
                board.kill()
                board.communicate()
    # all three answered every step in time, the board included
    assert result.failed is None and result.steps_run == 15 and result.robots_lost == ()
    assert result.missed_deadlines == 0
    assert "joined run board with policy wallfollow" in err, err[-2000:]
    joined = [e.robot for e in events(tmp_path / "b.mcap") if e.name == "robot_joined"]
    assert sorted(joined) == [0, 1, 2]
    answers = trajectories(tmp_path / "b.mcap")["robot/2/pose"]
    board_commands = {m.command().step for m in answers if isinstance(m, Answer)}
    assert board_commands >= set(range(1, 16)), sorted(board_commands)


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(240)
def test_the_commands_run_it_and_the_analyser_tables_it_like_any_policy(tmp_path: Path) -> None:
    base = ["--scenario", "sim2", "--robots", "3", "--max-steps", "25", "--out", str(tmp_path / "runs"), "--json"]
    for policy, extra in (("wallfollow", ["--set", "wallfollow.step_m=0.4"]), ("wallfollow", ["--inproc"])):
        done = run(command("pvfh-orchestrate", *base, "--policy", policy, *extra))
        assert done.returncode == 0, done.stderr[-2000:]
        assert json.loads(done.stdout.strip().splitlines()[-1])["policy"] == policy
    done = run(command("pvfh-orchestrate", *base, "--inproc", "--policy", "pvfh", "--runs", "2"))
    assert done.returncode == 0, done.stderr[-2000:]
    done = run(command("pvfh-analyze", str(tmp_path / "runs"), "--out", str(tmp_path / "analysis")))
    assert done.returncode == 0, done.stderr[-2000:]
    rows = json.loads((tmp_path / "analysis" / "table.json").read_text())
    assert sorted((r["policy"], r["runs"]) for r in rows) == [("pvfh", 2), ("wallfollow", 1), ("wallfollow", 1)]
    assert any("wallfollow.step_m=0.4" in r["variant"] for r in rows), rows
    assert "wallfollow" in (tmp_path / "analysis" / "table.md").read_text()
    pairs = json.loads((tmp_path / "analysis" / "pairwise.json").read_text())
    assert any(p["policy"] == "wallfollow" for p in pairs), pairs


# ------------------------------------------------------------------ broken plugins: exit 2, named


def _install(tmp_path: Path, dist: str, files: dict[str, str], entry_points: dict[str, str]) -> Path:
    """Build distribution `dist` from `files` and pip-install it (offline) into a folder of its own."""
    project = tmp_path / dist
    lines = "\n".join(f'{name} = "{value}"' for name, value in entry_points.items())
    files = {
        "pyproject.toml": textwrap.dedent(
            f"""
            [build-system]
            requires = ["setuptools>=70.1"]
            build-backend = "setuptools.build_meta"
            [project]
            name = "{dist}"
            version = "0.1.0"
            [tool.setuptools]
            packages = ["{dist.replace("-", "_")}"]
            [project.entry-points."{ENTRY_POINT_GROUP}"]
            """
        )
        + lines
        + "\n",
        **files,
    }
    for rel, text in files.items():
        (project / rel).parent.mkdir(parents=True, exist_ok=True)
        (project / rel).write_text(textwrap.dedent(text))
    site = tmp_path / f"{dist}.site"
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(site)]
    done = subprocess.run([*pip, str(project)], capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return site


BROKEN_MODULES = {
    "pvfh_broken_plugins/__init__.py": "",
    "pvfh_broken_plugins/needs_missing.py": """
        import pvfh_no_such_dependency  # not installed anywhere

        Policy = None
        """,
    "pvfh_broken_plugins/shapes.py": """
        from dataclasses import dataclass
        from typing import Annotated, ClassVar

        from pvfh_swarm.policy import Contact, Move, PolicyBase, RandomStream, Range, RobotState


        class NotAPolicy:
            name: ClassVar[str] = "notapolicy"

            def decide(self, state, contact, rng):
                return Move(0.0, 0.0)


        @dataclass(frozen=True)
        class GapConfig:
            gap_m: Annotated[float, Range(gt=0.0)] = -1.0  # its own default is out of its range


        class BadConfig(PolicyBase):
            name: ClassVar[str] = "badconfig"
            Config = GapConfig


        class CannotBuild(PolicyBase):  # loads and checks out, but its constructor fails
            name: ClassVar[str] = "cannotbuild"

            def __init__(self, walk, config):
                raise RuntimeError("needs a lidar")


        class NoParams(PolicyBase):  # fine: a plugin without a Config
            name: ClassVar[str] = "noparams"

            def __init__(self, walk, config):
                super().__init__(walk)

            def decide(self, state, contact, rng):
                return self.walk.explore(state, rng)


        class Shadow(PolicyBase):
            name: ClassVar[str] = "pvfh"

            def __init__(self, walk, config):
                super().__init__(walk)
        """,
}
BROKEN = "pvfh-broken-plugins"
SHADOW = "pvfh-shadow-plugin"


@pytest.fixture(scope="module")
def broken_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """An environment (PYTHONPATH) with a package of three broken plugins and a good one installed."""
    eps = {
        "brokenimport": "pvfh_broken_plugins.needs_missing:Policy",
        "notapolicy": "pvfh_broken_plugins.shapes:NotAPolicy",
        "badconfig": "pvfh_broken_plugins.shapes:BadConfig",
        "noparams": "pvfh_broken_plugins.shapes:NoParams",
        "cannotbuild": "pvfh_broken_plugins.shapes:CannotBuild",
    }
    site = _install(tmp_path_factory.mktemp("broken"), BROKEN, BROKEN_MODULES, eps)
    # after the folder, the PYTHONPATH already set (bench/mutation.py's import tree of the mutated copy)
    return {"PYTHONPATH": os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")]))}


@pytest.fixture(scope="module")
def shadow_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """An environment with a plugin that takes a built-in's name."""
    files = {"pvfh_shadow_plugin/__init__.py": BROKEN_MODULES["pvfh_broken_plugins/shapes.py"]}
    eps = {"pvfh": "pvfh_shadow_plugin:Shadow"}
    return {"PYTHONPATH": str(_install(tmp_path_factory.mktemp("shadow"), SHADOW, files, eps))}


def _each_cli(policy: str, *more: str) -> list[list[str]]:
    """The three commands that take a policy, each asked to run `policy` (none gets as far as a bus)."""
    port = free_tcp_port()
    return [
        command("pvfh-orchestrate", "--policy", policy, "--robots", "2", "--max-steps", "5", *more),
        command("pvfh-world", "--policy", policy, "--listen", f"tcp/127.0.0.1:{port}", *more),
        command("pvfh-agent", "--id", "0", "--policy", policy, "--connect", f"tcp/127.0.0.1:{port}"),
    ]


def _refused(done: subprocess.CompletedProcess[str], *named: str) -> str:
    assert done.returncode == 2, (done.returncode, done.stderr[-2000:])
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), done.stderr
    assert all(n in lines[0] for n in named), lines[0]
    assert "Traceback" not in done.stderr
    return lines[0]


@pytest.mark.parametrize(
    ("policy", "problem"),
    [
        ("brokenimport", "cannot import pvfh_broken_plugins.needs_missing:Policy: ModuleNotFoundError"),
        ("notapolicy", "is not a subclass of pvfh_swarm.policy.PolicyBase"),
        ("badconfig", "bad Config default"),
    ],
)
def test_a_broken_plugin_exits_2_naming_it_and_its_package_in_every_command(
    broken_env: dict[str, str], policy: str, problem: str
) -> None:
    for argv in _each_cli(policy):
        _refused(run(argv, broken_env), f"policy plugin {policy!r}", f"package {BROKEN}", problem)


def test_a_broken_plugin_in_a_policy_map_or_a_scenario_group_is_refused_naming_where(
    broken_env: dict[str, str], tmp_path: Path
) -> None:
    """The record checks that each group's policy loads; the command also builds it, naming the map or the group."""
    base = ["--robots", "2", "--max-steps", "2", "--inproc", "--out", str(tmp_path / "runs")]
    built = "cannot be built as pvfh_broken_plugins.shapes.CannotBuild(walk, config): RuntimeError: needs a lidar"
    mixed = run(command("pvfh-orchestrate", *base, "--policy-map", "0=vfh,1=cannotbuild"), broken_env)
    _refused(mixed, "--policy-map: policy plugin 'cannotbuild'", f"package {BROKEN}", built)
    text = (ROOT / "config" / "scenarios" / "sim1.toml").read_text().replace("robots = 1", "robots = 2")
    text = text.replace("positions = [[", "positions = [[1.0, 1.0], [")
    scenario = tmp_path / "groups.toml"
    scenario.write_text(
        text
        + '\n[[groups]]\nids = "0"\npolicy = "vfh"\n\n[[groups]]\nname = "odd"\nids = "1"\npolicy = "cannotbuild"\n'
    )
    grouped = run(command("pvfh-orchestrate", *base, "--scenario", str(scenario)), broken_env)
    _refused(grouped, "groups (odd): policy plugin 'cannotbuild'", f"package {BROKEN}", built)
    assert not (tmp_path / "runs").exists()


def test_a_broken_plugin_named_by_a_scenario_table_exits_2_naming_it(broken_env: dict[str, str]) -> None:
    for argv in _each_cli("vfh", "--set", "brokenimport.speed=1")[:2]:  # the agent takes no --set
        _refused(run(argv, broken_env), "table 'brokenimport'", f"package {BROKEN}", "cannot import")


def test_a_plugin_named_like_a_builtin_is_refused_by_the_commands_that_read_the_plugins(
    shadow_env: dict[str, str],
) -> None:
    for argv in _each_cli("pvfh")[:2]:
        _refused(run(argv, shadow_env), "policy plugin 'pvfh'", f"package {SHADOW}", "name of a built-in")
    # a robot asked for a plugin reads the plugins, and refuses it too
    _refused(run(_each_cli("wallfollow")[2], shadow_env), "policy plugin 'pvfh'", f"package {SHADOW}")


def test_a_bad_value_in_a_plugin_table_exits_2_naming_the_field_and_the_package() -> None:
    for argv in _each_cli("wallfollow", "--set", "wallfollow.step_m=-1")[:2]:
        _refused(run(argv), "field 'wallfollow.step_m'", "expected a number > 0", "package pvfh-wallfollow")


def test_a_plugin_without_config_runs_beside_broken_ones_and_refuses_a_table(broken_env: dict[str, str]) -> None:
    """Only the plugin named is imported, so its broken siblings do not matter; it has no parameters."""
    done = run(
        command(
            "pvfh-orchestrate",
            "--policy",
            "noparams",
            "--inproc",
            "--robots",
            "2",
            "--max-steps",
            "3",
            "--out",
            str(Path(broken_env["PYTHONPATH"].split(os.pathsep)[0]).parent / "runs"),
        ),
        broken_env,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    refused = run(command("pvfh-orchestrate", "--policy", "noparams", "--set", "noparams.speed=1"), broken_env)
    _refused(
        refused, "field 'noparams.speed'", "policy plugin 'noparams' (package pvfh-broken-plugins) has no parameters"
    )
