"""Every log carries the Foxglove channels of `orchestrator.view.scene`, with or without foxglove-sdk."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader

from pvfh_swarm.config.loader import load_scenario
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.inproc import run_logged
from pvfh_swarm.orchestrator.runner import Zenoh, run
from pvfh_swarm.orchestrator.view.channels import (
    CHANNELS,
    COVERAGE_TOPIC,
    LOG_TOPIC,
    MAP_TOPIC,
    ROBOTS_TOPIC,
    SCENE_TOPIC,
    TICK_TOPIC,
)
from pvfh_swarm.orchestrator.view.foxglove import FILE_COVERAGE_EVERY
from pvfh_swarm.orchestrator.view.scene import ORIENTATION_DIGITS, POSITION_DIGITS, _pose, decode_grid, grid_cells
from pvfh_swarm.world.coverage import CoverageGrid

Frames = dict[str, list[tuple[int, Any]]]


def foxglove_view(path: Path) -> tuple[dict[str, tuple[str, str, str]], Frames]:
    """The log's Foxglove channels (encoding, schema name, schema encoding) and their messages."""
    channels: dict[str, tuple[str, str, str]] = {}
    frames: Frames = defaultdict(list)
    topics = [c.topic for c in CHANNELS]
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=topics):
            assert schema is not None
            channels[channel.topic] = (channel.message_encoding, schema.name, schema.encoding)
            assert json.loads(schema.data)["title"] == schema.name
            frames[channel.topic].append((message.log_time, json.loads(message.data)))
    return channels, frames


def check(path: Path, robots: int, steps: int, obstacles: int, final_coverage: float) -> Frames:
    channels, frames = foxglove_view(path)
    assert channels == {c.topic: ("json", c.schema_name, "jsonschema") for c in CHANNELS}
    ticks = frames[TICK_TOPIC]
    assert [t["step"] for _, t in ticks] == list(range(steps + 1))
    stamps = {ns: t["step"] for ns, t in ticks}
    # Every step's frames, stamped with the step's tick time.
    for topic in (ROBOTS_TOPIC, SCENE_TOPIC):
        assert [stamps[ns] for ns, _ in frames[topic]] == list(range(steps + 1)), topic
    for _, frame in frames[ROBOTS_TOPIC]:
        assert frame["frame_id"] == "world" and len(frame["poses"]) == robots
        for p in frame["poses"]:
            q = p["orientation"]
            assert abs(q["z"] ** 2 + q["w"] ** 2 - 1.0) < 1e-5  # components rounded to 6 decimals
            assert 0.0 <= p["position"]["x"] <= 20.0 and 0.0 <= p["position"]["y"] <= 20.0
    # The map once, before the first step's other frames.
    (map_frame,) = frames[MAP_TOPIC]
    ids = [e["id"] for e in map_frame[1]["entities"]]
    assert "field" in ids and sum(i.startswith("obstacle") for i in ids) == obstacles
    assert map_frame[0] == ticks[0][0]
    # The grid every FILE_COVERAGE_EVERY steps, and once at the end for the last step.
    grids = frames[COVERAGE_TOPIC]
    periodic = [stamps[ns] for ns, _ in grids if ns in stamps]
    assert periodic == list(range(0, steps + 1, FILE_COVERAGE_EVERY))
    assert len(grids) == len(periodic) + (steps % FILE_COVERAGE_EVERY != 0)
    final_grid = decode_grid(grids[-1][1])
    assert np.count_nonzero(final_grid == 255) / free_cells() == final_coverage
    assert any("run_started" in m["message"] for _, m in frames[LOG_TOPIC])
    return frames


def free_cells() -> int:
    s = load_scenario("sim2")
    return CoverageGrid(s.field, s.coverage, s.obstacles).free_count


def test_inproc_log_has_foxglove_channels(tmp_path: Path) -> None:
    r = run_logged(RunConfig.from_scenario("sim2", run_id="fox", max_steps=25), tmp_path / "f.mcap")
    frames = check(tmp_path / "f.mcap", 10, r.steps_run, len(load_scenario("sim2").obstacles), r.final_coverage)
    contacts = [e for _, m in frames[SCENE_TOPIC] for e in m["entities"] if e["id"] == "contacts"]
    assert len(contacts) == r.steps_run + 1 and any(e["spheres"] for e in contacts)  # sim2 has obstacles to hit
    assert all(len(e["spheres"]) == len(e["arrows"]) for e in contacts)


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(120)
def test_distributed_log_has_foxglove_channels(tmp_path: Path) -> None:
    s = RunConfig.from_scenario("sim2", run_id="foxd", policy="vfh", robots=3, max_steps=10)
    r = run(s, Zenoh(), tmp_path / "f.mcap")
    assert r.failed is None
    check(tmp_path / "f.mcap", 3, 10, len(load_scenario("sim2").obstacles), r.final_coverage)


def test_the_file_side_needs_no_foxglove_sdk(tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['foxglove'] = None\n"
        "from pathlib import Path\n"
        "from pvfh_swarm import RunConfig, run\n"
        "s = RunConfig.from_scenario('sim2', run_id='nosdk', robots=2, max_steps=5)\n"
        f"run(s, log=Path({str(tmp_path / 'n.mcap')!r}))\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    channels, frames = foxglove_view(tmp_path / "n.mcap")
    assert set(channels) == {c.topic for c in CHANNELS}
    assert len(frames[TICK_TOPIC]) == 6


def test_the_grid_schema_marks_its_data_base64() -> None:
    grid = next(c for c in CHANNELS if c.topic == COVERAGE_TOPIC)
    assert json.loads(grid.schema)["properties"]["data"]["contentEncoding"] == "base64"


def test_a_fine_grid_is_shown_pooled() -> None:
    covered = np.zeros((600, 300), dtype=bool)
    covered[:3, :3] = True  # one shown cell, fully covered
    covered[3, 0] = True  # one of the nine cells of the shown cell above it
    cells, factor = grid_cells(covered, max_side=200)
    assert factor == 3 and cells.shape == (200, 100)
    assert cells[0, 0] == 255 and cells[1, 0] == round(255 / 9) and cells.sum() == 255 + round(255 / 9)
    small, factor = grid_cells(covered[:100, :100], max_side=200)
    assert factor == 1 and (small == covered[:100, :100] * 255).all()


def _rounded_pose(x: float, y: float, heading: float, z: float) -> dict[str, Any]:
    """What a pose shown was before its rounding was made cheaper: `round` on every component."""
    p, q = POSITION_DIGITS, ORIENTATION_DIGITS
    return {
        "position": {"x": round(x, p), "y": round(y, p), "z": round(z, p)},
        "orientation": {
            "x": 0.0,
            "y": 0.0,
            "z": round(math.sin(heading / 2.0), q),
            "w": round(math.cos(heading / 2.0), q),
        },
    }


def test_a_pose_shown_is_rounded_as_round_rounds_it_byte_for_byte() -> None:
    """The frames' bytes did not move: halfway-looking decimals, -0.0, tiny, huge and non-finite values too."""
    rng = np.random.default_rng(11)
    values = [0.0, -0.0, 2.00005, -2.00005, 0.00005, -0.00004, 1e-9, -1e-9, 1e15, 123456.78905]
    values += [math.inf, -math.inf, math.nan, *(k * 0.00005 for k in range(-400, 400))]
    values += rng.uniform(-100.0, 100.0, 3000).tolist() + (np.round(rng.uniform(-60, 60, 3000), 5) + 5e-5).tolist()
    values += rng.normal(0.0, 1e6, 1000).tolist()
    # a ulp or a few either side of a tie of the 4th decimal, and of the 2**51 the arithmetic stops at
    ties = [(k + 0.5) / 10**POSITION_DIGITS for k in rng.integers(-(10**7), 10**7, 500).tolist()] + [199_999.99995]
    values += [np.nextafter(t, t + d * math.inf).item() for t in ties for d in (-1, 1)] + ties
    values += [t + d * math.ulp(t) * 3 for t in ties for d in (-1, 1)]
    edges = [2.0**51 / 10**POSITION_DIGITS, 2.0**51 / 10**ORIENTATION_DIGITS, 2.0**52 / 10**POSITION_DIGITS]
    values += [e * f * sign for e in edges for f in (1 - 1e-15, 1.0, 1 + 1e-15) for sign in (1, -1)]
    values += [1e12 + k * 1.37e-4 for k in range(200)] + [2**53 + 0.5, 1e300, 5e-324]
    values += np.frombuffer(rng.bytes(8 * 2000), dtype=np.float64).tolist()  # any bits: NaNs, subnormals, huge
    for i, x in enumerate(values):
        y, heading, z = values[-1 - i], values[(7 * i) % len(values)], (0.0, -0.0, 0.05, 0.1, -0.01, x)[i % 6]
        heading = heading if math.isfinite(heading) else 1.0  # sin and cos have none to give
        shown, rounded = _pose(x, y, heading, z), _rounded_pose(x, y, heading, z)
        assert msgspec.json.encode(shown) == msgspec.json.encode(rounded), (x, y, heading, z)
