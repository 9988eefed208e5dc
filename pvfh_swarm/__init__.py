"""pvfh-swarm: a Zenoh-distributed swarm robotics runtime reproducing p-VFH (Sakamoto & Kunii).

The parts live in the repository's top-level folders and import as
`pvfh_swarm.<part>` (setuptools `package-dir`, see pyproject.toml):

- `pvfh_swarm.protocol`: the wire contract (keys, messages, codec, bus);
- `pvfh_swarm.config`: scenarios and policy configs, the config layer below world and agent;
- `pvfh_swarm.world`: the world authority (geometry, coverage, engine, node);
- `pvfh_swarm.agent`: one robot (walk, policies, brain, node);
- `pvfh_swarm.orchestrator`: runs, recorder, fault injection;
- `pvfh_swarm.analysis`: logs into tables, statistics, figures, experiments.
- `pvfh_swarm.policy`: the API for policy plugins (docs/PLUGINS.md).
"""


def package_version() -> str:
    """The installed pvfh-swarm version ("0+unknown" when run from a tree that is not installed)."""
    from importlib import metadata  # here, not at the top: robot processes import this package

    try:
        return metadata.version("pvfh-swarm")
    except metadata.PackageNotFoundError:
        return "0+unknown"
