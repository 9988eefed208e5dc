"""Helper for tests/test_recorder.py: record messages until killed.

Usage: ``python tests/_kill_writer.py OUT.mcap REPORT_EVERY``

Writes msgpack payloads ``{"key": key, "seq": n}`` round-robin over `KEYS` (log time =
global message index, so log-time order is write order) and prints the number of
messages written so far after every REPORT_EVERY messages, so the test can wait for a
condition instead of sleeping. It never closes the file on its own; as a safety net it
exits (without finishing the file) after `MAX_RUNTIME_S` in case nobody kills it.
"""

from __future__ import annotations

import os
import sys
import time

import msgpack

from pvfh_swarm.orchestrator.log.format import SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE
from pvfh_swarm.orchestrator.log.recorder import McapRecorder

KEYS = (*(f"pvfh/kill/robot/{robot}/pose" for robot in range(3)), "pvfh/kill/world/step")
METADATA = {"run": "kill", "seed": "3"}
SCENARIO = b'[world]\nname = "kill"\n'
MAX_RUNTIME_S = 60.0


def main(path: str, report_every: int) -> None:
    """Record forever (until killed, or `MAX_RUNTIME_S`), reporting progress on stdout."""
    deadline = time.monotonic() + MAX_RUNTIME_S
    recorder = McapRecorder(path, METADATA, [(SCENARIO_ATTACHMENT, SCENARIO_MEDIA_TYPE, SCENARIO)])
    seq = dict.fromkeys(KEYS, 0)
    n = 0
    while time.monotonic() < deadline:
        key = KEYS[n % len(KEYS)]
        recorder.write(key, msgpack.packb({"key": key, "seq": seq[key]}), log_time_ns=n)
        seq[key] += 1
        n += 1
        if n % report_every == 0:
            print(n, flush=True)
    # Leave the file unfinished, exactly as a kill would.
    os._exit(3)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
