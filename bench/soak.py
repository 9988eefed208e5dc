"""The whole test suite, round after round, beside busy loops: does it pass on a loaded machine?

    python bench/soak.py [--rounds 10] [--busy 2] [--json] [-- PYTEST_ARGS...]

Starts `--busy` processes that spin (`while True: pass`), so that on this
project's two-core machines every test runs with the cores taken, then runs
`python -m pytest -q -p no:cacheprovider` (and any arguments after `--`) in
this checkout up to `--rounds` times, stopping at the first round that fails.
Prints one line per round (its pytest summary line, minutes and the highest
1-minute load average read during it) and, at the end, how many rounds passed
in a row (with `--json`, also the rounds and the checkout's commit as one JSON
line); a round that fails has its whole output kept in a temporary file (its
path printed). Exit 0 only if every round passed. The
busy loops are stopped by their pid when it ends, however it ends. It takes
the machine for hours (a round is 10-15 minutes here): not part of CI.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SPIN = "while True: pass"


def _summary(output: str) -> str:
    """Pytest's last line (`1329 passed in 812.3s`), or what stands last if it printed none."""
    lines = [line for line in output.strip().splitlines() if line.strip()]
    return lines[-1].strip("= ") if lines else "(no output)"


LOAD_EVERY_S = 10.0
"""How often a round's load average is read: a round's `load` is the highest 1-minute average read."""


def _round(cmd: list[str]) -> tuple[subprocess.CompletedProcess[str], float]:
    """One run of `cmd` (its output kept) and the highest 1-minute load average read while it ran, so that a
    round that failed on a machine loaded beyond the busy loops says so. The run is killed if this is."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = os.getloadavg()[0]
    try:
        while True:
            try:
                out, err = proc.communicate(timeout=LOAD_EVERY_S)
                break
            except subprocess.TimeoutExpired:  # still running: communicate again keeps what was read
                peak = max(peak, os.getloadavg()[0])
    except BaseException:
        proc.kill()
        proc.communicate()  # reaps it and closes its pipes
        raise
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err), max(peak, os.getloadavg()[0])


def _commit() -> str:
    """The checkout's commit, with "+changes" if its tracked files differ from it ("" outside git)."""
    git = ["git", "-C", str(ROOT)]
    head = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True, check=False)
    if head.returncode != 0:
        return ""
    dirty = subprocess.run([*git, "diff", "--quiet", "HEAD"], capture_output=True, check=False).returncode != 0
    return head.stdout.strip() + ("+changes" if dirty else "")


def soak(rounds: int, busy: int, pytest_args: list[str], say: Callable[..., None] = print) -> list[dict[str, object]]:
    """Run the suite up to `rounds` times beside `busy` spinning processes; stop at the first failure."""
    spinners = [subprocess.Popen([sys.executable, "-c", SPIN]) for _ in range(busy)]
    done: list[dict[str, object]] = []
    try:
        for n in range(1, rounds + 1):
            t0 = time.monotonic()
            cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *pytest_args]
            run, peak = _round(cmd)
            minutes = (time.monotonic() - t0) / 60
            line = _summary(run.stdout)
            done.append({"round": n, "returncode": run.returncode, "summary": line, "minutes": minutes, "load": peak})
            ok = "passed" if run.returncode == 0 else "FAILED"
            say(f"round {n}: {ok}: {line} ({minutes:.1f} min, load up to {peak:.1f})", flush=True)
            if run.returncode != 0:
                failed = [line for line in run.stdout.splitlines() if line.startswith(("FAILED", "ERROR"))]
                fd, kept = tempfile.mkstemp(prefix=f"soak-round{n}-", suffix=".txt")
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    f.write(run.stdout + run.stderr)
                say("\n".join(failed) or run.stdout[-4000:])
                say(f"the round's whole output: {kept}")
                done[-1]["output"] = kept
                break
    finally:
        for p in spinners:
            p.kill()
            p.wait()
    return done


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=10, help="rounds at most (default 10)")
    ap.add_argument("--busy", type=int, default=2, help="spinning processes beside the suite (default 2)")
    ap.add_argument("--json", action="store_true", help="print the rounds as one JSON line at the end")
    ap.add_argument("pytest_args", nargs="*", help="after --: passed to pytest")
    args = ap.parse_args()
    commit = _commit()  # before the rounds: the checkout soaked, even if it moves meanwhile
    done = soak(args.rounds, args.busy, args.pytest_args)
    row = [r["returncode"] == 0 for r in done]
    in_a_row = row.index(False) if False in row else len(row)
    print(f"{in_a_row} of {args.rounds} rounds passed in a row beside {args.busy} busy loops")
    if args.json:
        print(json.dumps({"rounds": done, "passed_in_a_row": in_a_row, "busy": args.busy, "commit": commit}))
    return 0 if in_a_row == args.rounds else 1


if __name__ == "__main__":
    sys.exit(main())
