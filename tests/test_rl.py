"""docs/RL.md as written: the environment snippet, and training the learned policy, then running it over Zenoh.

examples/learned-policy is installed with pip (offline, no dependencies) into a
folder of its own that only these commands see (their PYTHONPATH), instead of
the docs' `pip install -e` into the test environment, where every other test
would meet one more plugin. The other commands run as the docs give them, from
a folder where `examples/` is this repository's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("pettingzoo", reason="the rl extra (pettingzoo, gymnasium) is not installed")

from pvfh_swarm.testing import check_policy

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "RL.md"
BIN = Path(sys.executable).parent


def blocks(kind: str) -> list[str]:
    """The doc's fenced code blocks of `kind` (``bash``, ``python``)."""
    return [b.split("\n", 1)[1] for b in DOC.read_text().split("```")[1::2] if b.startswith(kind + "\n")]


def test_the_environment_snippet_runs(capsys: pytest.CaptureFixture[str]) -> None:
    snippet = next(b for b in blocks("python") if "parallel_env(" in b and "sample()" in b)
    exec(compile(snippet, str(DOC), "exec"), {})
    assert 0.0 < float(capsys.readouterr().out.strip()) < 1.0


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """examples/learned-policy installed into a folder of its own."""
    site = tmp_path_factory.mktemp("learned") / "site"
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(site)]
    done = subprocess.run(
        [*pip, str(ROOT / "examples" / "learned-policy")], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return site


def shell(line: str, cwd: Path, site: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(site), "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "COLUMNS": "400"}
    return subprocess.run(["bash", "-c", line], cwd=cwd, env=env, capture_output=True, text=True, timeout=200)


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(300)
def test_train_then_run_the_learned_policy_over_zenoh(
    plugin_site: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The weights' episode in the environment is the run the robot processes make with them."""
    lines = [ln.split("  #")[0].strip() for ln in blocks("bash")[-1].splitlines() if ln.strip()]
    assert lines[0] == "pip install -e examples/learned-policy"  # done by plugin_site, into a folder of its own
    train, orchestrate = lines[1:]
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    trained = shell(train, tmp_path, plugin_site)
    assert trained.returncode == 0, trained.stderr[-3000:]
    out = trained.stdout.strip().splitlines()
    start = float(out[0].removeprefix("start: return "))
    best = float(out[-2].rsplit("best ", 1)[1].rstrip(")"))
    assert best > start + 0.1, out  # it learned: the doc's numbers (0.09 -> ~0.38)
    episode: dict[str, Any] = json.loads(out[-1])
    weights = (tmp_path / "weights.txt").read_text().strip()
    assert len(weights.split(",")) == 16

    ran = shell(orchestrate, tmp_path, plugin_site)
    assert ran.returncode == 0, ran.stderr[-3000:]
    result = json.loads(ran.stdout.strip().splitlines()[-1])
    assert "--inproc" not in orchestrate and result["failed"] is None and result["missed_deadlines"] == 0
    assert (result["policy"], result["seed"], result["robots"]) == ("learned", episode["seed"], 3)
    assert (result["final_coverage"], result["steps_run"]) == (episode["final_coverage"], episode["steps_run"])

    monkeypatch.syspath_prepend(str(plugin_site))
    monkeypatch.delitem(sys.modules, "pvfh_learned", raising=False)  # so that it is gone again after the test
    from pvfh_learned import Learned, LearnedConfig

    assert check_policy(Learned, LearnedConfig(weights=weights)).contacts > 0
    check_policy(Learned)  # the zero weights the commands build it with before a run


def test_the_docs_excerpts_are_the_examples_code() -> None:
    """Each line of the training loop and plugin shown in docs/RL.md is a line of examples/learned-policy."""
    example = ROOT / "examples" / "learned-policy"
    lines = [ln for p in example.rglob("*.py") for ln in p.read_text().splitlines()]
    source = {ln.strip() for ln in lines} | {ln.split("  #")[0].strip() for ln in lines}
    shown = [b for b in blocks("python") if "def episode" in b or "class Learned" in b]
    assert len(shown) == 2
    missing = [ln.strip() for b in shown for ln in b.splitlines() if ln.strip() and ln.strip() != "..."]
    missing = [ln for ln in missing if ln not in source and ln.split("  #")[0].strip() not in source]
    assert missing == []
