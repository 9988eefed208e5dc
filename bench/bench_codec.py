"""Cost of the wire codec: encode and decode of one message of every kind.

For each kind (a feedback with and without a contact, since the contact is the
only nested map) it times, as the median over many repetitions of the mean of
back-to-back calls:

- `encode_<kind>_us`: `codec.encode(msg)`, validation included (a message that
  encodes also decodes);
- `decode_<kind>_us`: `codec.decode(payload)`, any kind;
- `decode_typed_<kind>_us`: the kind's typed decoder (`codec.decoder(cls)`),
  what a node listening on that kind's key runs;
- `unchecked_decode_<kind>_us`: msgspec's untyped msgpack decode of the same
  bytes into dicts and lists, no validation: the floor a validating decoder
  is measured against in the same run;
- `bytes_<kind>`: the payload size.

Usage:

    python bench/bench_codec.py
    python bench/bench_codec.py --samples 51 --inner 5000 --json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import msgspec

from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.protocol import codec
from pvfh_swarm.protocol.messages import (
    NO_ROBOT,
    Answer,
    Command,
    Contact,
    Event,
    Feedback,
    Message,
    Pose,
    RunInfo,
    Tick,
)


def timing_us(call: Callable[[], object], samples: int, inner: int) -> float:
    """Median over `samples` of the mean time of `inner` back-to-back calls, in us."""
    for _ in range(inner):
        call()
    times = []
    for _ in range(samples):
        start = time.perf_counter_ns()
        for _ in range(inner):
            call()
        times.append((time.perf_counter_ns() - start) / inner / 1000.0)
    return statistics.median(times)


def samples() -> dict[str, Message]:
    """One message of every kind, sized as a 10-robot run on sim2 sends them (pose and command: as protocol
    versions 2-3 sent them, read in old logs; the answer that carries both since version 4)."""
    contact = Contact(x=4.9, y=10.0, bearing=1.2, d_star=0.05, nx=-1.0, ny=0.0)
    pose = Pose(robot=3, step=120, x=4.85, y=9.95, heading=1.2)
    command = Command(robot=3, step=121, heading=2.5, distance=0.8, avoid=False)
    return {
        "pose": pose,
        "command": command,
        "answer": Answer.of(pose, command),
        "feedback": Feedback(
            robot=3, step=120, x=4.85, y=9.95, heading=1.2, centre_x=10.0, centre_y=10.0, executed=True, contact=contact
        ),
        "feedback_free": Feedback(
            robot=3, step=120, x=4.85, y=9.95, heading=1.2, centre_x=10.0, centre_y=10.0, executed=True, contact=None
        ),
        "tick": Tick(step=120, coverage=0.4375, live=tuple(range(10)), centre_x=10.0, centre_y=10.0),
        "event": Event(step=120, name="deadline_missed", robot=NO_ROBOT, detail="", value=2000.0),
        "run_info": RunInfo(
            run_id="bench-1",
            config=RunConfig.from_scenario(
                "sim2", run_id="bench-1", seed=42, max_steps=200, robots=10, overrides=["pvfh.sectors=36"]
            ).to_msgpack(),
        ),
    }


def measure(samples_n: int, inner: int) -> dict[str, float]:
    """Every figure listed in the module docstring."""
    out: dict[str, float] = {}
    unchecked = msgspec.msgpack.Decoder()
    for name, msg in samples().items():
        payload = codec.encode(msg)
        assert codec.decode(payload) == msg
        out[f"encode_{name}_us"] = timing_us(lambda msg=msg: codec.encode(msg), samples_n, inner)
        out[f"decode_{name}_us"] = timing_us(lambda p=payload: codec.decode(p), samples_n, inner)
        typed = codec.decoder(type(msg))
        out[f"decode_typed_{name}_us"] = timing_us(lambda p=payload, d=typed: d.decode(p), samples_n, inner)
        out[f"unchecked_decode_{name}_us"] = timing_us(lambda p=payload: unchecked.decode(p), samples_n, inner)
        out[f"bytes_{name}"] = float(len(payload))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=31, help="repetitions; the median is reported")
    ap.add_argument("--inner", type=int, default=2000, help="back-to-back calls per repetition")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of name: value lines")
    args = ap.parse_args(argv)
    if args.samples < 1 or args.inner < 1:
        ap.error("--samples and --inner must be at least 1")
    out = measure(args.samples, args.inner)
    if args.json:
        print(json.dumps({k: round(v, 4) for k, v in out.items()}))
    else:
        for k, v in out.items():
            print(f"{k}: {v:.0f} bytes" if k.startswith("bytes_") else f"{k}: {v:.3f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
