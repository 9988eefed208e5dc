"""The config layer, below world and agent: scenarios, policy configs and the scenario of a run.

- `fields`: the one TOML-table-to-config-class validator (types, ranges, errors naming field and line);
- `scenario`: the scenario schema (frozen sections, units in the names, valid ranges);
- `loader`: scenario files and overrides into a validated `Scenario`;
- `policies`: each policy's typed config and the policy names;
- `run`: the scenario of a run (file or RunInfo, overrides, robot count, step cap).

Pure standard library, so robot processes load it cheaply.
"""
