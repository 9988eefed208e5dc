"""`pvfh_swarm.testing.check_policy`: it passes every installed policy and catches each breach of the contract.

Each breach is a small policy package written to a folder outside the repository and
imported from there, as a plugin author's own package would be.
"""

from __future__ import annotations

import importlib
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

from pvfh_swarm.agent.policies import policy_class
from pvfh_swarm.config.policies import installed_plugins
from pvfh_swarm.testing import PolicyContractError, check_policy

BUILTINS = ("none", "backstep", "stress", "vfh", "pvfh")
ALL_POLICIES = (*BUILTINS, *(e.name for e in installed_plugins()))


@pytest.mark.parametrize("name", ALL_POLICIES)
def test_every_installed_policy_keeps_the_contract(name: str) -> None:
    report = check_policy(policy_class(name))  # type: ignore[arg-type]
    assert report.name == name and report.decisions > 100 and report.contacts > 10


def test_a_goal_scenario_and_a_config_of_its_own() -> None:
    from pvfh_swarm.config.policies import PvfhConfig

    cls: Any = policy_class("pvfh")
    report = check_policy(cls, PvfhConfig(sectors=8, scope="on_contact"), scenario="sec3", robots=2, seeds=(4,))
    assert report.contacts > 0
    with pytest.raises(PolicyContractError, match=r"config: .* is not a PvfhConfig"):
        check_policy(cls, object())


HEADER = """
import math
from dataclasses import dataclass
from typing import ClassVar
from pvfh_swarm.policy import Move, PolicyBase, TWO_PI, wrap_angle
"""


def policy_from(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, module: str, body: str) -> Any:
    """The class `Bad` of a package `module` written to `tmp_path` with `body`, imported from there."""
    package = tmp_path / module
    package.mkdir()
    (package / "__init__.py").write_text(HEADER + textwrap.dedent(body))
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    try:
        return importlib.import_module(module).Bad
    finally:
        monkeypatch.delitem(sys.modules, module, raising=False)


def decide(body: str, extra: str = "") -> str:
    """A plugin class `Bad` (name "bad") whose decide is `body`."""
    return (
        extra
        + "\nclass Bad(PolicyBase):\n    name: ClassVar[str] = 'bad'\n\n    def __init__(self, walk, config):\n"
        + (
            "        super().__init__(walk)\n\n    def decide(self, state, contact, rng):\n"
            + textwrap.indent(textwrap.dedent(body), "        ")
        )
    )


BREACHES = {
    "global_random": ("import random\n", "return Move(random.random() * TWO_PI, 0.1)", "determinism"),
    "clock": (
        "from time import monotonic\n",
        "return self.walk.explore(state, rng)",
        "no world access: .* imports time",
    ),
    "world": (
        "import pvfh_swarm.world.engine\n",
        "return self.walk.explore(state, rng)",
        "no world access: .* imports pvfh_swarm.world",
    ),
    "nan": (
        "",
        "return Move(math.nan if contact else 0.0, 0.1)",
        r"valid moves: decide returned heading_rad=nan, not a finite number in \[0, 2pi\)$",
    ),
    "unwrapped": (
        "",
        "return Move(state.heading_rad + math.pi, 0.1)",
        r"valid moves: decide returned heading_rad=[0-9.]+, not a finite number in \[0, 2pi\) \(wrap_angle",
    ),
    "negative": (
        "",
        "return Move(0.0, -0.5 if contact else 0.5)",
        r"valid moves: decide returned distance_m=-0.5, not a finite number",
    ),
    "too_far": (
        "",
        "return Move(0.0, 1000.0 if contact else 0.5)",
        r"valid moves: decide returned distance_m=1000.0, not a finite number in \[0, 28.284\] m$",
    ),
    "not_a_move": ("", "return (0.0, 1.0)", "valid moves: decide returned tuple \\(0.0, 1.0\\), not a Move"),
    "avoid_not_bool": (
        "",
        "return Move(0.0, 0.1, avoid=1 if contact else False)",
        "valid moves: decide returned avoid=1, not a bool",
    ),
    "distance_bool": (
        "",
        "return Move(0.0, True if contact else 0.1)",
        "valid moves: decide returned distance_m=True, not a finite number",
    ),
    "unknown_event": (
        "class Unknown:\n    name, detail = 'no_such_event', ''\n",
        "self.drain_events = lambda: [Unknown()] if contact else []\nreturn self.walk.explore(state, rng)",
        "valid moves: policy bad emitted an event named 'no_such_event', not one of EVENT_NAMES",
    ),
    "broadcast_str": ("", "return Move(0.0, 0.1, broadcast='hi')", "valid moves: broadcast of str is not"),
    "broadcast_big": ("", "return Move(0.0, 0.1, broadcast=b'x' * 1025)", "valid moves: broadcast of 1025 bytes"),
    "shared": (
        "SEEN = {}\n",
        """
        if contact is None:
            SEEN['h'] = wrap_angle(state.x_m)
            return self.walk.explore(state, rng)
        return Move(SEEN['h'], 0.2, avoid=True)
        """,
        "no global state: seed 1: robot 0's inputs replayed",
    ),
}


@pytest.mark.parametrize("breach", list(BREACHES))
def test_each_breach_is_caught_naming_the_rule(breach: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    extra, body, message = BREACHES[breach]
    cls = policy_from(tmp_path, monkeypatch, f"bad_{breach}", decide(body, extra))
    with pytest.raises(PolicyContractError, match=f"policy 'bad' \\(bad_{breach}.Bad\\): {message}"):
        check_policy(cls)


def test_the_same_policy_done_right_passes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The control for the breaches above: the harness itself accepts a well-behaved policy of the same shape."""
    body = "return self.back_step(state) if contact else self.walk.explore(state, rng)"
    check_policy(policy_from(tmp_path, monkeypatch, "good_one", decide(body)))


SHAPES = {
    "no_name": (
        "class Bad(PolicyBase):\n    def decide(self, state, contact, rng):\n        return Move(0.0, 0.0)\n",
        "shape: it sets no name",
    ),
    "not_frozen": (
        "@dataclass\nclass C:\n    k: float = 1.0\n\nclass Bad(PolicyBase):\n    name: ClassVar[str] = 'bad'\n"
        "    Config: ClassVar[type] = C\n",
        "shape: its Config must be a frozen dataclass",
    ),
    "no_default": (
        "@dataclass(frozen=True)\nclass C:\n    k: float\n\nclass Bad(PolicyBase):\n    name: ClassVar[str] = 'bad'\n"
        "    Config: ClassVar[type] = C\n",
        "shape: Config field 'k' needs a default",
    ),
    "constructor": (
        "class Bad(PolicyBase):\n    name: ClassVar[str] = 'bad'\n\n    def __init__(self, walk):\n"
        "        super().__init__(walk)\n",
        r"shape: cannot be built as cls\(walk, config\): TypeError",
    ),
}


@pytest.mark.parametrize("shape", list(SHAPES))
def test_a_class_of_the_wrong_shape_is_refused(shape: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    source, message = SHAPES[shape]
    cls = policy_from(tmp_path, monkeypatch, f"bad_shape_{shape}", source)
    with pytest.raises(PolicyContractError, match=message):
        check_policy(cls)
    with pytest.raises(PolicyContractError, match=r"is not a subclass of pvfh_swarm\.policy\.PolicyBase"):
        check_policy(dict)


def test_the_documented_plugin_and_its_contract_test_run_as_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """docs/PLUGINS.md: the `Turn` policy it shows, as `my_turn_policy`, and the test it shows calling check_policy."""
    docs = (Path(__file__).resolve().parents[1] / "docs" / "PLUGINS.md").read_text()
    blocks = [b.split("\n", 1)[1] for b in docs.split("```")[1::2] if b.startswith("python\n")]
    policy_code = next(b for b in blocks if "class Turn(PolicyBase)" in b)
    test_code = next(b for b in blocks if "def test_turn_keeps_the_contract" in b)
    (tmp_path / "my_turn_policy.py").write_text(policy_code)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "my_turn_policy", raising=False)
    namespace: dict[str, Any] = {}
    exec(compile(test_code, "docs/PLUGINS.md", "exec"), namespace)
    namespace["test_turn_keeps_the_contract"]()
    monkeypatch.delitem(sys.modules, "my_turn_policy", raising=False)
