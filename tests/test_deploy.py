"""The shipped Zenoh configs (deploy/*.json5) parse and carry the large-swarm profile of the embedded router."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from pvfh_swarm.protocol.transports.zenoh_bus import SWARM_PROFILE, zenoh_config

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"


@pytest.mark.parametrize("path", sorted(DEPLOY.glob("*.json5")), ids=lambda p: p.name)
def test_shipped_configs_carry_the_swarm_profile(path: Path) -> None:
    conf = zenoh.Config.from_file(str(path))
    mode = json.loads(conf.get_json("mode"))
    for key, value in SWARM_PROFILE[mode].items():
        assert json.loads(conf.get_json(key)) == value, key
    built = zenoh_config(mode, config_file=path)  # the file's values win, the profile fills in the rest
    for key, value in SWARM_PROFILE[mode].items():
        assert json.loads(built.get_json(key)) == value, key
