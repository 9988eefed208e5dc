"""The sweep specs shipped with pvfh-swarm (``*.toml``): `pvfh-experiment sweep NAME` finds them by name.

The format is docs/EXPERIMENTS.md's; `pvfh_swarm.analysis.spec` reads it.
"""
