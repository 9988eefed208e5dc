"""The log carries Foxglove's well-known JSON channels: poses of the swarm and the obstacle scene."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from pvfh_swarm.config.run import load_run_scenario
from pvfh_swarm.orchestrator.distributed import run_distributed
from pvfh_swarm.orchestrator.foxglove import ROBOTS_TOPIC, SCENE_TOPIC
from pvfh_swarm.orchestrator.inproc import run_logged
from pvfh_swarm.orchestrator.runspec import RunSpec


def foxglove_view(path: Path) -> tuple[dict[str, tuple[str, str, str]], dict[str, list[dict[str, object]]]]:
    channels: dict[str, tuple[str, str, str]] = {}
    messages: dict[str, list[dict[str, object]]] = {ROBOTS_TOPIC: [], SCENE_TOPIC: []}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=[ROBOTS_TOPIC, SCENE_TOPIC]):
            assert schema is not None
            channels[channel.topic] = (channel.message_encoding, schema.name, schema.encoding)
            json.loads(schema.data)  # the schema is valid JSON
            messages[channel.topic].append(json.loads(message.data))
    return channels, messages


def check(path: Path, robots: int, steps: int, obstacles: int) -> None:
    channels, messages = foxglove_view(path)
    assert channels[ROBOTS_TOPIC] == ("json", "foxglove.PosesInFrame", "jsonschema")
    assert channels[SCENE_TOPIC] == ("json", "foxglove.SceneUpdate", "jsonschema")
    poses = messages[ROBOTS_TOPIC]
    assert len(poses) == steps + 1  # step 0 and every step
    for frame in poses:
        assert frame["frame_id"] == "world" and len(frame["poses"]) == robots  # type: ignore[arg-type]
        for p in frame["poses"]:  # type: ignore[attr-defined]
            q = p["orientation"]
            assert abs(q["z"] ** 2 + q["w"] ** 2 - 1.0) < 1e-9
            assert 0.0 <= p["position"]["x"] <= 20.0 and 0.0 <= p["position"]["y"] <= 20.0
    static = messages[SCENE_TOPIC][0]["entities"]
    ids = [e["id"] for e in static]  # type: ignore[attr-defined]
    assert "field" in ids and sum(i.startswith("obstacle") for i in ids) == obstacles


def test_inproc_log_has_foxglove_channels(tmp_path: Path) -> None:
    s = load_run_scenario("sim2", robots=None, max_steps=12)
    run_logged(RunSpec("fox", s, "pvfh", 1, 12, "inproc"), tmp_path / "f.mcap")
    check(tmp_path / "f.mcap", 10, 12, len(s.obstacles))


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(120)
def test_distributed_log_has_foxglove_channels(tmp_path: Path) -> None:
    s = load_run_scenario("sim1", robots=None, max_steps=10)
    run_distributed(RunSpec("foxd", s, "vfh", 1, 10, "zenoh"), tmp_path / "f.mcap")
    check(tmp_path / "f.mcap", 1, 10, len(s.obstacles))
