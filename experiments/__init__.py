"""Experiments: many runs, defined once and read together.

- `spec`: a sweep spec (``*.toml``, docs/EXPERIMENTS.md) into jobs; the specs shipped with
  pvfh-swarm sit beside this file and `pvfh-experiment sweep NAME` finds them by name;
- `jobs`: one job, its run record and its log's name; `executors`: where jobs run (this
  process, local processes, a Dask cluster), each through `pvfh_swarm.orchestrator.runner.run`;
- `sweep`: a spec's jobs run and read into one table; `tables`, `plots`, `report`: that table
  summarised, drawn and written up; `phase`: the phase-diagram sweep;
- `calibrate`: the walk's sigma fitted to the paper's curve; `cli`: `pvfh-experiment`.

`pvfh_swarm.analysis` reads logs; this package makes them.
"""
