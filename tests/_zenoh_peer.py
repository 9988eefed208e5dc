"""A Zenoh client process for the conformance tests: declares a token, then publishes.

Run by `tests/test_bus_conformance.py` with `sys.executable`; the test kills it.

    python tests/_zenoh_peer.py --connect tcp/127.0.0.1:7447 --token peer/alive --key peer/hello
"""

from __future__ import annotations

import argparse
import time

from pvfh_swarm.protocol.transports.zenoh_bus import ZenohBus, zenoh_config

PUBLISH_PERIOD_S = 0.02
"""Publish rate: a subscriber that joins late still sees a sample soon."""


def main(connect: str, token: str, key: str) -> None:
    """Connect as a client, declare `token`, publish on `key` until killed."""
    with ZenohBus(zenoh_config("client", connect=[connect], connect_timeout_ms=10_000)) as bus:
        bus.declare_token(token)
        seq = 0
        while True:
            bus.publish(key, seq.to_bytes(8, "little"))
            seq += 1
            time.sleep(PUBLISH_PERIOD_S)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--connect", required=True, help="router endpoint")
    parser.add_argument("--token", required=True, help="liveliness token key")
    parser.add_argument("--key", required=True, help="key to publish on")
    args = parser.parse_args()
    main(args.connect, args.token, args.key)
