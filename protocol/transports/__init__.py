"""The buses that carry the protocol: `memory` (one process, one virtual clock), `zenoh_bus`
(Eclipse Zenoh sessions, the distributed runtime), with `scheduler` (the in-process clock and
timers) and `security` (TLS and user/password credentials for a Zenoh router).

Every transport implements `pvfh_swarm.protocol.bus.Bus`; nothing above the protocol imports a
transport except where a run is wired (the runner, the CLIs, the tests).
"""
