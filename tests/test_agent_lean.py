"""A robot process stays light: what `pvfh-agent` imports, and its command line.

Every check that imports runs in a fresh interpreter (a subprocess), since this
test process has long since loaded numpy, typer and the rest.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

HEAVY = (
    *("numpy", "typer", "click", "rich", "matplotlib", "mcap", "dataclasses", "json", "socket"),
    *("typing_extensions", "inspect"),
)
"""What no robot process may load: not needed to decide a step, and milliseconds to tens of ms and MB each.

`dataclasses`: ~1.5 ms for the module and ~0.5 ms for each class it makes (its methods are compiled
at import, one `exec` each); the robot's own classes are msgspec Structs, made in C. `json` (~0.1 MB)
and `socket` (~0.25 MB, with select, selectors and array): msgspec.json reads and writes Zenoh's
config values, and only tests and benches look for a free port. `typing_extensions` (~1.8 MB with
`inspect`, `ast` and `dis`): msgspec takes it when installed, as in this project's dev environment,
unless the agent's `lean_imports` hides it (`test_a_plugin_may_still_import_typing_extensions`).
"""

PROBE = textwrap.dedent(
    """
    import importlib.abc, sys

    HEAVY = set(sys.argv[1].split(","))
    importers = {}

    class Spy(importlib.abc.MetaPathFinder):
        # Records which pvfh_swarm module first pulled each heavy package in.
        def find_spec(self, name, path=None, target=None):
            if name in HEAVY:
                frame, who = sys._getframe(1), "<outside pvfh_swarm>"
                while frame is not None:
                    mod = frame.f_globals.get("__name__", "")
                    if mod.startswith("pvfh_swarm"):
                        who = mod
                        break
                    frame = frame.f_back
                importers.setdefault(name, set()).add(who)
            return None

    sys.meta_path.insert(0, Spy())

    import pvfh_swarm.agent.cli  # the entry module, and everything it imports
    from pvfh_swarm.agent.brain import RobotBrain
    from pvfh_swarm.agent.policies import POLICY_NAMES
    from pvfh_swarm.config.loader import load_scenario, with_robots
    from pvfh_swarm.protocol.messages import Contact, Feedback

    scenario = with_robots(load_scenario("sim2"), 2)
    hit = Contact(x=1.0, y=1.1, bearing=1.5, d_star=0.02, nx=0.0, ny=-1.0)
    for policy in POLICY_NAMES:  # build every built-in brain and step it, with and without a contact
        brain = RobotBrain(1, policy, scenario, 7)
        for step, contact in enumerate((None, hit, hit, None)):
            brain.on_feedback(Feedback(1, step, 1.0, 1.0, 0.0, 5.0, 5.0, True, contact))
    zenoh_at_entry = "zenoh" in sys.modules
    # What the agent imports once its flags are good: the transport, and its session's config.
    from pvfh_swarm.protocol.transports.zenoh_bus import zenoh_config
    zenoh_config("client", connect=["tcp/127.0.0.1:7447"], lease_ms=1000, connect_timeout_ms=-1)
    loaded = sorted(m for m in HEAVY if m in sys.modules)
    import json  # itself one of HEAVY: only now
    print(json.dumps({
        "loaded": loaded,
        "importers": {k: sorted(v) for k, v in importers.items()},
        "zenoh": zenoh_at_entry,
    }))
    """
)


@pytest.fixture(scope="module")
def probe() -> dict[str, object]:
    """What a fresh interpreter loads for the agent entry module, every built-in brain and the transport."""
    done = subprocess.run(
        [sys.executable, "-c", PROBE, ",".join(HEAVY)], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    result: dict[str, object] = json.loads(done.stdout)
    return result


def test_agent_process_loads_no_heavy_module(probe: dict[str, object]) -> None:
    """The goal (issue 9): with the built-in policies, none of HEAVY is in sys.modules."""
    assert probe["loaded"] == [], f"loaded: {probe['loaded']}, imported by: {probe['importers']}"


def test_importing_the_entry_module_leaves_zenoh_for_later(probe: dict[str, object]) -> None:
    """zenoh is imported once the flags are good, so --help and bad flags cost no transport."""
    assert probe["zenoh"] is False


def test_a_plugin_may_still_import_typing_extensions() -> None:
    """Hidden while msgspec loads, typing_extensions stays importable, and msgspec still reads Structs."""
    code = textwrap.dedent(
        """
        import importlib.util, sys
        assert importlib.util.find_spec("typing_extensions"), "typing_extensions is not installed here"
        import pvfh_swarm.agent.cli
        assert "typing_extensions" not in sys.modules, "loaded with msgspec"
        import typing_extensions, msgspec
        class Reading(msgspec.Struct):
            value: typing_extensions.Annotated[float, msgspec.Meta(ge=0)]
        print(msgspec.msgpack.decode(msgspec.msgpack.encode(Reading(1.5)), type=Reading).value)
        """
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert (done.returncode, done.stdout.strip()) == (0, "1.5"), done.stderr[-2000:]


# ------------------------------------------------------------------ the command line


def agent(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pvfh_swarm.agent.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def test_version() -> None:
    done = agent("--version")
    assert done.returncode == 0
    assert done.stdout.startswith("pvfh-agent ") and "(protocol " in done.stdout


def test_help_names_every_flag_and_the_exit_codes() -> None:
    done = agent("--help")
    assert done.returncode == 0
    for flag in ("--id", "--policy", "--connect", "--run-id", "--config", "--join-timeout", "--lease-ms", "--user"):
        assert flag in done.stdout
    assert "--password-file" in done.stdout and "--version" in done.stdout
    assert "Exit 0 when the run finished" in done.stdout


@pytest.mark.parametrize(
    ("args", "named"),
    [
        ((), "--id"),
        (("--id", "-1"), "--id"),
        (("--id", "three"), "--id"),
        (("--id", "\u0663", "--connect-timeout", "0"), "--id: '\u0663' is not an integer"),  # int() reads robot 3
        (("--id", "1_0", "--connect-timeout", "0"), "--id: '1_0' is not an integer"),  # int() reads robot 10
        (("--id", "1", "--lease-ms", "1_000", "--connect-timeout", "0"), "--lease-ms: '1_000' must be milliseconds"),
        (("--id", "1", "--lease-ms", "99"), "--lease-ms: '99' must be milliseconds in [100, 3600000]"),
        (("--id", "1", "--lease-ms", "3600001"), "--lease-ms: '3600001' must be milliseconds in [100, 3600000]"),
        # A port Zenoh cannot connect to was tried until the connect timeout (a minute), then "Timeout!".
        (("--id", "1", "--connect", "tcp/127.0.0.1:99999"), "--connect 'tcp/127.0.0.1:99999': expected tcp/HOST:PORT"),
        (("--id", "1", "--connect", "tcp/127.0.0.1:0"), "with a port in 1..65535"),
        (("--id", "1", "--connect", "tcp/a:1,127.0.0.1:7447"), "--connect '127.0.0.1:7447': expected PROTOCOL/ADDRESS"),
        (("--id", "1", "--join-timeout", "0"), "--join-timeout"),
        (("--id", "1", "--join-timeout", "nan"), "--join-timeout"),
        (("--id", "1", "--join-timeout", "\u0663"), "--join-timeout: '\u0663' is not a number"),  # float(): 3.0
        (("--id", "1", "--connect-timeout", "1_0"), "--connect-timeout: '1_0' is not a number"),  # float(): 10.0
        (("--id", "1", "--lease-ms", "0"), "--lease-ms"),
        (("--id", "1", "--bogus"), "--bogus"),
        (("--id", "1", "--policy", "astar"), "--policy"),
        (("--id", "1", "--run-id", "a/b"), "run id"),
        (("--id", "1", "--user", "robot1"), "--password-file"),
        (("--id", "1", "--config", "/nonexistent/board.json5"), "/nonexistent/board.json5"),
        (("--id", "1", "--connect", "tcp/\udcff:7447"), "--connect 'tcp/\\udcff:7447': not UTF-8"),  # a byte 0xff
    ],
)
def test_bad_flags_exit_2_with_one_line_naming_the_flag(args: tuple[str, ...], named: str) -> None:
    done = agent(*args)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and named in lines[0], done.stderr
    assert done.stdout == ""


def test_no_world_to_join_exits_2() -> None:
    from pvfh_swarm.protocol.transports.zenoh_bus import free_tcp_port

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    done = agent("--id", "0", "--connect", endpoint, "--join-timeout", "0.5", "--connect-timeout", "0.5")
    assert done.returncode == 2
    assert "cannot connect to the world" in done.stderr or "could not join" in done.stderr, done.stderr
