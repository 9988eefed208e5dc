"""Does a viewer slow the run? Distributed sim2 with and without the live view, and with a stalled client.

    python bench/bench_view.py [--repeats 3] [--steps 200] [--robots 10] [--json]

Runs sim2 distributed (world and agent processes over Zenoh on loopback,
80% stop disabled, so every run is the full step count) in four ways, in
turn, `--repeats` times: no view; `--view` with nobody connected; `--view`
with a client reading everything; `--view` with that client plus a stalled
one (subscribed to every channel, never reads, a 4 KiB receive buffer);
then the same run in one process (`--inproc`) without a view, with one nobody
watches and with one a client reads. The step time is the median gap between
consecutive ticks in the log. Prints
the median over runs of it (and the least and greatest) as `name: value unit`
lines (or one JSON object with --json), and the live view's own counters
(steps rendered and dropped) of the last run.
"""

from __future__ import annotations

import argparse
import itertools
import json
import socket
import statistics
import sys
import tempfile
import threading
from pathlib import Path

from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.orchestrator.distributed import run_distributed
from pvfh_swarm.orchestrator.inproc import run_logged
from pvfh_swarm.orchestrator.log.reader import read_log
from pvfh_swarm.orchestrator.view.live import LiveView

MODES = ("no_view", "view_idle", "view_reader", "view_stalled")
INPROC_MODES = ("inproc_no_view", "inproc_view_idle", "inproc_view_reader")


def _client(url: str, rcvbuf: int | None) -> ClientConnection:
    host, port = url.removeprefix("ws://").split(":")
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.connect((host, int(port)))
    ws = connect(url, sock=sock, subprotocols=[Subprotocol("foxglove.sdk.v1")], max_size=None).__enter__()
    channels: list[int] = []
    while len(channels) < 6:  # serverInfo, then the advertisements
        frame = ws.recv(timeout=10)
        if isinstance(frame, str) and json.loads(frame)["op"] == "advertise":
            channels += [c["id"] for c in json.loads(frame)["channels"]]
    subs = [{"id": i + 1, "channelId": c} for i, c in enumerate(channels)]
    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    return ws


def _drain(ws: ClientConnection, counter: list[int]) -> None:
    try:
        while True:
            ws.recv()
            counter[0] += 1
    except Exception:  # closed by the server at the end of the run
        return


def step_ms(path: Path) -> float:
    times = [r.log_time_ns for r in read_log(path).messages if r.topic.endswith("/world/step")]
    return statistics.median(b - a for a, b in itertools.pairwise(times)) / 1e6


def one(mode: str, spec: RunConfig, path: Path) -> tuple[float, dict[str, int]]:
    if mode == "no_view":
        run_distributed(spec, path)
        return step_ms(path), {}
    if mode == "inproc_no_view":
        run_logged(spec, path)
        return step_ms(path), {}
    view = LiveView(scenario_of(spec), 0)
    clients: list[ClientConnection] = []
    got = [0]
    try:
        if mode in ("view_reader", "view_stalled", "inproc_view_reader"):
            reader = _client(view.ws_url, None)
            clients.append(reader)
            threading.Thread(target=_drain, args=(reader, got), daemon=True).start()
        if mode == "view_stalled":
            clients.append(_client(view.ws_url, 4096))
        view.subscriptions.wait(lambda s: s.count == 6 * len(clients), 10)
        if mode.startswith("inproc"):
            run_logged(spec, path, view=view.on_message)
        else:
            run_distributed(spec, path, mirror=view.on_message)
    finally:
        view.close(linger_s=0.0)
        for ws in clients:
            ws.__exit__(None, None, None)
    counters = {"rendered": view.steps_rendered, "dropped": view.steps_dropped, "reader_frames": got[0]}
    return step_ms(path), counters


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    base = RunConfig.from_scenario(
        "sim2", robots=args.robots, max_steps=args.steps, overrides=["coverage.target_ratio=1.0"]
    )
    times: dict[str, list[float]] = {m: [] for m in MODES + INPROC_MODES}
    counters: dict[str, dict[str, int]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            for mode in MODES + INPROC_MODES:
                spec = base.replace(run_id=f"bv-{mode}-{k}".replace("_", "-"), seed=1 + k)
                ms, c = one(mode, spec, Path(tmp) / f"{spec.run_id}.mcap")
                times[mode].append(ms)
                counters[mode] = c
    out: dict[str, float] = {}
    for m, v in times.items():
        out[f"step_ms_{m}"] = round(statistics.median(v), 3)
        out[f"step_ms_{m}_min"] = round(min(v), 3)
        out[f"step_ms_{m}_max"] = round(max(v), 3)
    for mode, c in counters.items():
        for name, value in c.items():
            out[f"{mode}_{name}"] = value
    if args.json:
        print(json.dumps(out))
    else:
        for name, value in out.items():
            print(f"{name}: {value}{' ms' if name.startswith('step_ms') else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
