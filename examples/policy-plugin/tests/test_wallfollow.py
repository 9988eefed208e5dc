"""The wall follower's own tests: its moves by hand, its config from a scenario, a run by name.

They use what a plugin author has: the plugin API (`pvfh_swarm.policy`), the
project's shipped checks (`pvfh_swarm.testing`), the plugin itself and the installed
commands. Run them with the plugin installed (`pip install -e examples/policy-plugin`):
`pytest examples/policy-plugin/tests`.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from pvfh_wallfollow import WallFollowConfig, WallFollower

from pvfh_swarm.policy import Contact, MetropolisWalk, Move, RandomStream, RobotState, WalkConfig
from pvfh_swarm.testing import check_policy


def walk() -> MetropolisWalk:
    return MetropolisWalk(WalkConfig())  # the default walk (a scenario's `[walk]` table)


def state(step: int = 1, last: Move | None = None) -> RobotState:
    return RobotState(
        robot=0, step=step, x_m=5.0, y_m=5.0, heading_rad=0.0, centre_x_m=10.0, centre_y_m=10.0, last_move=last
    )


# A robot heading east meets a wall on its east side: the hit point is east of it and the
# wall's normal points back west, (-1, 0).
EAST_WALL = Contact(x=5.2, y=5.0, bearing=0.0, d_star=0.2, nx=-1.0, ny=0.0)


@pytest.mark.parametrize(("wall", "heading_deg"), [("right", 90.0 + 20.0), ("left", 270.0 - 20.0)])
def test_a_contact_turns_along_the_wall_tilted_away_from_it(wall: str, heading_deg: float) -> None:
    # wall on the right: north (the east wall to the robot's right), tilted 20 deg west, off it.
    policy = WallFollower(walk(), WallFollowConfig(wall=wall))  # type: ignore[arg-type]
    move = policy.decide(state(), EAST_WALL, RandomStream.for_robot(1, 0))
    assert move.avoid and move.distance_m == 0.5
    assert math.degrees(move.heading_rad) == pytest.approx(heading_deg)


def test_it_follows_for_follow_steps_then_explores() -> None:
    policy = WallFollower(walk(), WallFollowConfig(follow_steps=3, step_m=0.25, away_deg=0.0))
    rng = RandomStream.for_robot(1, 0)
    moves = [policy.decide(state(1), EAST_WALL, rng)]
    moves += [policy.decide(state(k, moves[-1]), None, rng) for k in (2, 3)]
    assert rng.drawn == 0, "following a wall draws no random number"
    assert all(m == Move(math.pi / 2, 0.25, avoid=True) for m in moves)
    explore = policy.decide(state(4, moves[-1]), None, rng)
    assert not explore.avoid and rng.drawn > 0


def test_a_new_contact_restarts_along_the_new_wall() -> None:
    policy = WallFollower(walk(), WallFollowConfig(follow_steps=5, away_deg=0.0))
    rng = RandomStream.for_robot(1, 0)
    policy.decide(state(1), EAST_WALL, rng)
    north_wall = Contact(x=5.0, y=5.2, bearing=math.pi / 2, d_star=0.2, nx=0.0, ny=-1.0)
    move = policy.decide(state(2), north_wall, rng)
    assert move.heading_rad == pytest.approx(math.pi)  # west: the north wall on the robot's right
    assert policy.steps_left == 4


def test_it_keeps_the_policy_contract() -> None:
    """pvfh-swarm's own contract checks (docs/PLUGINS.md): valid moves, determinism, no world access or global state."""
    assert check_policy(WallFollower).contacts > 0  # robots of a real engine run met obstacles
    check_policy(WallFollower, WallFollowConfig(wall="left", follow_steps=6), scenario="sec3", seeds=(3,))


def _orchestrate(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("pvfh-orchestrate")
    argv = [str(exe), "--inproc", "--scenario", "sim1", "--max-steps", "8", "--out", str(tmp_path), "--json", *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp_path)


def test_it_runs_by_name_with_its_table_set_from_the_command_line(tmp_path: Path) -> None:
    done = _orchestrate(tmp_path, "--policy", "wallfollow", "--set", "wallfollow.follow_steps=4")
    assert done.returncode == 0, done.stderr[-2000:]
    row = json.loads(done.stdout.strip().splitlines()[-1])
    assert row["policy"] == "wallfollow" and row["steps_run"] >= 1


def test_a_bad_value_in_its_table_exits_2_naming_the_field(tmp_path: Path) -> None:
    done = _orchestrate(tmp_path, "--policy", "wallfollow", "--set", "wallfollow.away_deg=120")
    assert done.returncode == 2
    assert "wallfollow.away_deg" in done.stderr and "pvfh-wallfollow" in done.stderr, done.stderr
