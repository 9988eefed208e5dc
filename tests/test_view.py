"""The live view and the replay, watched by a real WebSocket client speaking the Foxglove protocol.

Live: a real distributed run (world and agent processes over Zenoh on
loopback, `--secure`), served by `pvfh-orchestrate --view` and, as one more
subscriber on the bus with the recorder's read-only credentials, by
`pvfh-view --connect`. The last robot is started by the test once both
clients have subscribed, so each must see every step. Replay: `pvfh-view
LOG.mcap` with play, pause, speed and seek.
"""

from __future__ import annotations

import gc
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from pvfh_swarm.config.loader import load_scenario
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.config.scenario import Scenario
from pvfh_swarm.orchestrator.cli import optional_port
from pvfh_swarm.orchestrator.inproc import run_inproc, run_logged
from pvfh_swarm.orchestrator.view.channels import (
    CHANNELS,
    COVERAGE_TOPIC,
    LOG_TOPIC,
    MAP_TOPIC,
    ROBOTS_TOPIC,
    SCENE_TOPIC,
    TICK_TOPIC,
    layout_path,
)
from pvfh_swarm.orchestrator.view.replay import REPLAY_STEP_S, ReplayLog
from pvfh_swarm.orchestrator.view.scene import SceneBuilder, decode_grid
from pvfh_swarm.protocol.messages import Message, Tick
from pvfh_swarm.protocol.transports.zenoh_bus import free_tcp_port

pytest.importorskip("foxglove", reason="the view tests need the 'view' extra")

from _foxglove_client import ENDED, PAUSE, PAUSED, PLAY, SUBPROTOCOL, FoxgloveClient

from pvfh_swarm.orchestrator.view.live import LiveView

SCHEMAS = {c.topic: c.schema_name for c in CHANNELS}
STEP_TOPICS = (ROBOTS_TOPIC, SCENE_TOPIC, COVERAGE_TOPIC, TICK_TOPIC)
# The map last: it is sent back on subscription, so receiving it proves the whole subscribe was handled.
SUBSCRIBE_ORDER = (ROBOTS_TOPIC, SCENE_TOPIC, COVERAGE_TOPIC, TICK_TOPIC, LOG_TOPIC, MAP_TOPIC)
URL_LINE = re.compile(r"\(WebSocket (ws://[0-9.]+:\d+);")


class Proc:
    """A child process whose stderr is read by a thread; `url()` waits for the announced WebSocket address."""

    def __init__(self, argv: list[str]) -> None:
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
        )
        self.lines: list[str] = []
        self._found = threading.Event()
        self._url = ""
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line)
            m = URL_LINE.search(line)
            if m:
                self._url = m.group(1)
                self._found.set()

    def url(self, timeout_s: float = 60.0) -> str:
        deadline = time.monotonic() + timeout_s
        while not self._found.wait(0.1):
            assert self.proc.poll() is None, "".join(self.lines)
            assert time.monotonic() < deadline, "no WebSocket address announced:\n" + "".join(self.lines)
        return self._url

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        self._thread.join(5)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()
        return code


def check_channels(client: FoxgloveClient) -> None:
    """The server speaks the SDK subprotocol and advertises every channel, JSON with our schema names."""
    assert client.subprotocol == SUBPROTOCOL
    advertised = {ch["topic"]: ch for ch in client.channels.values()}
    for topic, name in SCHEMAS.items():
        ch = advertised[topic]
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("json", name, "jsonschema")
        assert json.loads(ch["schema"])["title"] == name


def connect_and_subscribe(url: str) -> FoxgloveClient:
    client = FoxgloveClient.open(url)
    assert client.wait_for(lambda: len(client.channels) == len(CHANNELS), 20), client.channels
    check_channels(client)
    client.subscribe(SUBSCRIBE_ORDER)
    assert client.wait_for(lambda: bool(client.on(MAP_TOPIC)), 20), "the map was not sent on subscription"
    return client


def steps_of(client: FoxgloveClient) -> list[int]:
    return [m.json()["step"] for m in client.on(TICK_TOPIC)]


def run_finished(client: FoxgloveClient) -> bool:
    return any("run_finished" in m.json()["message"] for m in client.on(LOG_TOPIC))


def check_every_step(client: FoxgloveClient, steps: int, robots: int) -> None:
    """Frames for every step 0..steps, each step's frames stamped with one time, and they parse."""
    assert steps_of(client) == list(range(steps + 1))
    ticks = client.on(TICK_TOPIC)
    stamp = {m.log_time_ns: m.json()["step"] for m in ticks}
    for topic in (ROBOTS_TOPIC, SCENE_TOPIC, COVERAGE_TOPIC):
        frames = client.on(topic)
        assert sorted(stamp[m.log_time_ns] for m in frames) == list(range(steps + 1)), topic
    for m in client.on(ROBOTS_TOPIC):
        poses = m.json()["poses"]
        assert len(poses) == robots
        ns = m.log_time_ns
        assert m.json()["timestamp"] == {"sec": ns // 10**9, "nsec": ns % 10**9}
    grid = decode_grid(client.on(COVERAGE_TOPIC)[-1].json())
    assert grid.shape == (80, 80) and grid.max() == 255  # 20 m / 0.25 m cells, some covered
    map_ids = {e["id"] for e in client.on(MAP_TOPIC)[0].json()["entities"]}
    assert "field" in map_ids and any(i.startswith("obstacle") for i in map_ids)


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(180)
def test_live_view_of_a_secure_distributed_run(tmp_path: Path) -> None:
    run, robots, steps = "viewrun", 2, 12
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    creds = tmp_path / "creds"
    orchestrator = Proc(
        [
            *(sys.executable, "-c", "from pvfh_swarm.orchestrator.cli import main; main()"),
            *("--scenario", "sim2", "--robots", str(robots), "--policy", "vfh", "--max-steps", str(steps)),
            *("--run-id", run, "--out", str(tmp_path), "--listen", endpoint, "--external-agents", "1"),
            *("--secure", "--credentials-dir", str(creds), "--no-progress", "--json", "--view", "0"),
        ]
    )
    viewer: Proc | None = None
    agent: subprocess.Popen[bytes] | None = None
    clients: list[FoxgloveClient] = []
    try:
        live = connect_and_subscribe(orchestrator.url())
        clients.append(live)
        viewer = Proc(
            [
                *(sys.executable, "-m", "pvfh_swarm.orchestrator.view.cli", "--connect", endpoint, "--run-id", run),
                *("--port", "0", "--user", "viewer", "--password-file", str(creds / "viewer.password")),
            ]
        )
        remote = connect_and_subscribe(viewer.url())
        clients.append(remote)
        # Both viewers are subscribed: now the last robot may join and the run start.
        agent = subprocess.Popen(
            [
                *(sys.executable, "-m", "pvfh_swarm.agent.cli", "--id", str(robots - 1), "--connect", endpoint),
                *("--run-id", run, "--user", f"robot{robots - 1}", "--password-file", str(creds / "robot1.password")),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for client in clients:
            got = client.wait_for(lambda c=client: run_finished(c), 120)  # type: ignore[misc]
            assert got, (steps_of(client), "".join(orchestrator.lines[-30:]))
        assert orchestrator.proc.wait(60) == 0, "".join(orchestrator.lines)
        assert orchestrator.proc.stdout is not None
        result = json.loads(orchestrator.proc.stdout.read())
        agent.wait(30)  # its exit code is the agent's business, tested with the agents
        assert viewer.proc.wait(30) == 0, "".join(viewer.lines)
    finally:
        for client in clients:
            client.close()
        if agent is not None and agent.poll() is None:
            agent.kill()
            agent.wait()
        if viewer is not None:
            viewer.stop()
        orchestrator.stop()
    steps_run = result["steps_run"]
    assert result["failed"] is None and steps_run == steps
    for client in clients:
        check_every_step(client, steps_run, robots)
    # One builder for both, so the two viewers show the same poses (only the stamps differ).
    assert [m.json()["poses"] for m in live.on(ROBOTS_TOPIC)] == [m.json()["poses"] for m in remote.on(ROBOTS_TOPIC)]
    # ... and the log's Foxglove channels carry the live view's frames byte for byte.
    assert file_frames(tmp_path / f"{run}.mcap", ROBOTS_TOPIC) == [m.payload for m in live.on(ROBOTS_TOPIC)]
    assert file_frames(tmp_path / f"{run}.mcap", TICK_TOPIC) == [m.payload for m in live.on(TICK_TOPIC)]


def file_frames(path: Path, topic: str) -> list[bytes]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(topics=[topic])]


@pytest.fixture
def small_log(tmp_path: Path) -> Path:
    s = RunConfig.from_scenario("sim2", run_id="small", seed=2, robots=3, max_steps=12)
    path = tmp_path / "small.mcap"
    run_logged(s, path)
    return path


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(120)
def test_replay_plays_pauses_and_seeks_by_step(small_log: Path) -> None:
    log = ReplayLog.load(small_log)
    assert len(log.steps) == 13
    replay = Proc([sys.executable, "-m", "pvfh_swarm.orchestrator.view.cli", str(small_log), "--port", "0"])
    client: FoxgloveClient | None = None
    try:
        client = FoxgloveClient.open(replay.url())
        assert client.wait_for(lambda: len(client.channels) == len(CHANNELS), 20)
        check_channels(client)
        info = client.server_info
        assert {"playbackControl", "time"} <= set(info["capabilities"])
        start = info["dataStartTime"]["sec"] * 10**9 + info["dataStartTime"]["nsec"]
        end = info["dataEndTime"]["sec"] * 10**9 + info["dataEndTime"]["nsec"]
        assert (start, end) == (log.time_of(0), log.time_of(12))
        client.subscribe(SUBSCRIBE_ORDER)
        # Paused at step 0, which a new subscriber is sent.
        assert client.wait_for(lambda: steps_of(client) == [0], 20)
        client.playback(PLAY, speed=20.0, request_id="go")
        # Data and control messages travel in separate queues: wait for both the state and the last step.
        ended = lambda: any(s.status == ENDED for s in client.states) and 12 in steps_of(client)  # noqa: E731
        assert client.wait_for(ended, 30), (client.states, steps_of(client))
        assert client.states[0].request_id == "go"
        check_every_step(client, 12, 3)
        ticks = client.on(TICK_TOPIC)
        assert [m.log_time_ns for m in ticks] == [log.time_of(k) for k in range(13)]  # one step per 0.1 s
        assert client.times == sorted(client.times) and client.times[-1] == log.time_of(12)
        # Seek back to step 5, paused: the state says so, and step 5 is shown again (the map with it).
        n_ticks, n_maps = len(ticks), len(client.on(MAP_TOPIC))
        client.playback(PAUSE, speed=1.0, seek_ns=log.time_of(5) + int(REPLAY_STEP_S * 1e9 / 2), request_id="seek")
        seeked = lambda: len(client.on(TICK_TOPIC)) > n_ticks and client.states[-1].request_id == "seek"  # noqa: E731
        assert client.wait_for(seeked, 20), client.states
        state = client.states[-1]
        assert (state.request_id, state.did_seek, state.status) == ("seek", True, PAUSED)
        assert state.current_time_ns == log.time_of(5)
        assert steps_of(client)[n_ticks:] == [5] and len(client.on(MAP_TOPIC)) == n_maps + 1
        # The rebuilt step-5 coverage is the one the run had at step 5.
        assert client.on(TICK_TOPIC)[-1].json()["coverage"] == client.on(TICK_TOPIC)[5].json()["coverage"]
        grid_at_5 = decode_grid(client.on(COVERAGE_TOPIC)[5].json())
        assert (decode_grid(client.on(COVERAGE_TOPIC)[-1].json()) == grid_at_5).all()
    finally:
        if client is not None:
            client.close()
        code = replay.stop()
    assert code == 0, "".join(replay.lines)


def inproc_messages(robots: int | None = None) -> list[Message]:
    s = RunConfig.from_scenario("sim2", run_id="msgs", robots=robots)
    out: list[Message] = []
    run_inproc(s, mirror=lambda msg, t: out.append(msg))
    return out


@pytest.mark.timeout(120)
def test_a_slow_viewer_drops_steps_and_never_holds_the_caller() -> None:
    """Messages handed over faster than the view can render them: it skips steps, the caller never waits."""
    s = load_scenario("sim2")
    msgs = inproc_messages()
    ticks = [m for m in msgs if isinstance(m, Tick)]
    # The test session's own heap out of the collector's way: its pauses would be timed too.
    gc.collect()
    gc.freeze()
    try:
        check_slow_viewer(s, msgs, ticks)
    finally:
        gc.unfreeze()


def check_slow_viewer(s: Scenario, msgs: list[Message], ticks: list[Tick]) -> None:
    # What rendering every step costs (the work a blocking view would put on the caller).
    builder = SceneBuilder(s)
    t0 = time.perf_counter()
    for m in msgs:
        for frame in builder.on_message(m, 1):
            frame.payload()
    render_all_s = time.perf_counter() - t0
    with LiveView(s, 0, lag_s=0.0) as view:
        watcher = FoxgloveClient.open(view.ws_url)
        stalled = FoxgloveClient.open(view.ws_url)  # subscribes, then never reads
        try:
            for c in (watcher, stalled):
                assert c.wait_for(lambda c=c: len(c.channels) == len(CHANNELS), 20)  # type: ignore[misc]
                c.subscribe(SUBSCRIBE_ORDER)
            assert watcher.wait_for(lambda: bool(watcher.on(MAP_TOPIC)), 20)
            assert view.subscriptions.wait(lambda sub: sub.count == 2 * len(CHANNELS), 20)
            t0 = time.perf_counter()
            for m in msgs:
                view.on_message(m, time.time_ns())
            feed_s = time.perf_counter() - t0
            final = ticks[-1].step
            assert watcher.wait_for(lambda: final in steps_of(watcher), 30)
            assert view.steps_seen == len(ticks)
            assert view.steps_dropped > 0 and view.steps_rendered + view.steps_dropped == len(ticks)
            assert len(watcher.on(TICK_TOPIC)) == view.steps_rendered
            # No holes: the rebuilt coverage is the world's, dropped steps included.
            assert view.coverage_ratio == ticks[-1].coverage
            # A view that rendered on the caller's thread would cost it at least render_all_s.
            assert feed_s < render_all_s / 2, (feed_s, render_all_s)
        finally:
            watcher.close()
            stalled.close()


def test_rebuilt_coverage_is_the_worlds_at_every_step() -> None:
    s = load_scenario("sim2")
    builder = SceneBuilder(s)
    seen = 0
    for m in inproc_messages():
        builder.on_message(m, 1)
        if isinstance(m, Tick):
            assert builder.coverage_ratio == m.coverage, m.step
            seen += 1
    assert seen > 100


def test_optional_port() -> None:
    assert optional_port(["--view"]) == ["--view=8765"]
    assert optional_port(["--view", "--json"]) == ["--view=8765", "--json"]
    assert optional_port(["--view", "9000", "--json"]) == ["--view", "9000", "--json"]
    assert optional_port(["--robots", "3"]) == ["--robots", "3"]


def test_without_the_extra_view_exits_2_naming_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from pvfh_swarm.orchestrator import cli
    from pvfh_swarm.orchestrator.view import cli as view_cli

    monkeypatch.setitem(sys.modules, "foxglove", None)  # what `import foxglove` meets without the extra
    log = tmp_path / "x.mcap"
    for main in (
        lambda: cli.main(["--inproc", "--max-steps", "2", "--out", str(tmp_path), "--view"]),
        lambda: view_cli.app([str(log)], prog_name="pvfh-view"),
        lambda: view_cli.app(["--connect", "tcp/127.0.0.1:1", "--run-id", "r"], prog_name="pvfh-view"),
    ):
        with pytest.raises(SystemExit) as exit_:
            main()
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert "pip install 'pvfh-swarm[view]'" in err and len(err.strip().splitlines()) == 1, err
    assert not list(tmp_path.glob("*.mcap"))  # refused before any run


def test_only_the_view_imports_foxglove_sdk() -> None:
    code = (
        "import sys\n"
        "import pvfh_swarm.agent.cli, pvfh_swarm.agent.node, pvfh_swarm.world.cli\n"
        "import pvfh_swarm.orchestrator.cli, pvfh_swarm.orchestrator.inproc, pvfh_swarm.orchestrator.distributed\n"
        "import pvfh_swarm.orchestrator.view.foxglove, pvfh_swarm.orchestrator.view.scene, pvfh_swarm.analysis.cli\n"
        "print(sorted(m for m in sys.modules if m == 'foxglove' or m.startswith('foxglove.')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"


def test_bad_input_exits_2_with_one_line(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from pvfh_swarm.orchestrator.view.cli import app

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    for argv in (
        [str(bad)],
        [str(tmp_path / "missing.mcap")],
        [],
        [str(bad), "--connect", "tcp/127.0.0.1:1"],
        ["--connect", "tcp/127.0.0.1:1"],
        ["--connect", "tcp/127.0.0.1:1", "--run-id", "bad id"],
        ["--connect", "tcp/127.0.0.1:1", "--run-id", "r", "--user", "recorder"],
        *(["--connect", e, "--run-id", "r"] for e in ("127.0.0.1:7447", "nope", "", "tcp/127.0.0.1:99999")),
        *(["--connect", "tcp/127.0.0.1:1", "--run-id", "r", "--timeout", t] for t in ("inf", "nan", "1e300", "0")),
    ):
        result = CliRunner().invoke(app, argv)
        assert result.exit_code == 2, (argv, result.output)
        assert result.stderr.startswith("error:") and len(result.stderr.strip().splitlines()) == 1, result.stderr
    missing = CliRunner().invoke(app, [str(tmp_path / "missing.mcap")])  # the path, then the reason in words
    assert missing.stderr.strip() == f"error: {tmp_path / 'missing.mcap'}: no such file or directory", missing.stderr


@pytest.mark.timeout(60)
def test_a_log_that_is_no_file_is_refused_not_waited_on(tmp_path: Path) -> None:
    """A named pipe as LOG: refused naming it (opening it used to wait for a writer, for ever); a folder too."""
    from typer.testing import CliRunner

    from pvfh_swarm.orchestrator.view.cli import app

    os.mkfifo(tmp_path / "pipe.mcap")
    (tmp_path / "folder.mcap").mkdir()
    for name in ("pipe.mcap", "folder.mcap"):
        result = CliRunner().invoke(app, [str(tmp_path / name), "--port", "0"])
        lines = result.stderr.strip().splitlines()
        assert result.exit_code == 2 and len(lines) == 1, (name, result.output)
        assert lines[0] == f"error: {tmp_path / name}: not a file (a run's MCAP log is one)", lines


def test_the_layout_shows_the_scene_topics() -> None:
    layout = json.loads(layout_path().read_text())
    panels = layout["configById"]
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert three_d["followTf"] == "world"
    assert set(three_d["topics"]) == {MAP_TOPIC, ROBOTS_TOPIC, SCENE_TOPIC, COVERAGE_TOPIC}
    assert three_d["topics"][COVERAGE_TOPIC]["colorField"] == "covered"
    text = json.dumps(layout)
    assert f"{TICK_TOPIC}.coverage" in text
    used = set(re.findall(r'"(/[a-z]+/[a-z]+)', text))
    assert used <= set(SCHEMAS), used - set(SCHEMAS)
    ids: Iterator[str] = iter(re.findall(r'"([A-Za-z0-9]+![a-z0-9]+)"', json.dumps(layout["layout"])))
    assert set(ids) == set(panels)


def test_layout_is_package_data() -> None:
    assert layout_path().is_file()
    assert os.path.basename(layout_path()) == "pvfh-swarm.json"


def test_the_server_speaks_the_sdk_subprotocol_only() -> None:
    """foxglove-sdk 0.30 picks `foxglove.sdk.v1` when offered both, and refuses `foxglove.websocket.v1` alone."""
    from websockets.exceptions import InvalidStatus

    s = load_scenario("sim1")
    with LiveView(s, 0) as view:
        both = FoxgloveClient.open(view.ws_url, ("foxglove.websocket.v1", SUBPROTOCOL))
        try:
            assert both.subprotocol == SUBPROTOCOL
        finally:
            both.close()
        with pytest.raises(InvalidStatus):
            FoxgloveClient.open(view.ws_url, ("foxglove.websocket.v1",))


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(180)
def test_clients_that_never_read_do_not_hold_the_orchestrators_exit(tmp_path: Path) -> None:
    """A WebSocket client that subscribes and never reads, and one that connects and never finishes its handshake.

    Before, the second held `pvfh-orchestrate --view` past its result line for as long as it stayed
    connected (foxglove-sdk's stop waits for every connection): now the command exits within its
    linger (1 s) and the stop's half second; the clients are still connected then.
    """
    import socket

    from websockets.sync.client import connect

    port = free_tcp_port()
    argv = [sys.executable, "-m", "pvfh_swarm.orchestrator.cli", "--inproc", "--scenario", "sim2", "--robots", "4"]
    argv += ["--max-steps", "30", "--view", str(port), "--out", str(tmp_path), "--json", "--no-progress"]
    proc = Proc(argv)
    try:
        proc.url()
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # the kernel holds little for it
        sock.connect(("127.0.0.1", port))
        with (
            socket.create_connection(("127.0.0.1", port), timeout=10) as mute,  # never sends its upgrade request
            # max_queue=1: the client's own reader stops after one frame (websockets' backpressure)
            connect(f"ws://127.0.0.1:{port}", sock=sock, subprotocols=[SUBPROTOCOL], max_queue=1) as ws,  # type: ignore[list-item]
        ):
            advertised = json.loads(ws.recv(timeout=10))
            while advertised.get("op") != "advertise":
                advertised = json.loads(ws.recv(timeout=10))
            subs = [{"id": i, "channelId": ch["id"]} for i, ch in enumerate(advertised["channels"])]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))  # the run starts: --view-wait is over
            assert proc.proc.stdout is not None
            line = proc.proc.stdout.readline()  # the result line
            result_at = time.monotonic()
            assert json.loads(line)["steps_run"] == 30, line
            code = proc.proc.wait(timeout=60)
            exit_s = time.monotonic() - result_at
            assert code == 0, "".join(proc.lines)
            assert exit_s < 10.0, exit_s  # linger 1 s + stop 0.5 s, room for a loaded machine; before: never
            mute.settimeout(5)
            assert mute.recv(1) == b""  # the server's end closed by its exit, while this client stayed
    finally:
        proc.stop()
