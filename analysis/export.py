"""The tables as text: Markdown for people, CSV and JSON for other programs.

Parquet (`runs.parquet`, `steps.parquet`) is `analysis.parquet`, apart because it
needs pyarrow.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pvfh_swarm.analysis.summary import PairwiseRow, SummaryRow, sort_key
from pvfh_swarm.analysis.tables import RunRow


def _fmt(value: float | None, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def _text(value: str) -> str:
    """A name as a table cell: `|` escaped, a character that is not printable (a newline, an escape
    sequence's ESC, a direction override) as its Python escape, so a log's names cannot break a row."""
    if value.isprintable() and "|" not in value:
        return value
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in value).replace("|", "\\|")


def _group(scenario: str, policy: str, variant: str) -> str:
    """A row's first three cells: scenario, policy, variant ("-" for none)."""
    return f"| {_text(scenario)} | {_text(policy)} | {_text(variant) or '-'} |"


def _rate(rate: float | None) -> str:
    return "-" if rate is None else f"{100.0 * rate:.0f}%"


def markdown_table(summary: Sequence[SummaryRow]) -> str:
    """The summary as a Markdown table (success rate over the runs that did not fail)."""
    head = (
        "| scenario | policy | variant | runs | failed | successes | success rate | steps mean ± std "
        "| 95% CI (bootstrap) | robots reached | robots lost | truncated logs |\n"
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
    )
    lines = []
    for s in summary:
        ci = f"[{_fmt(s.steps_ci95[0], 1)}, {_fmt(s.steps_ci95[1], 1)}]" if s.steps_ci95 else "-"
        ms = f"{_fmt(s.steps_mean)} ± {_fmt(s.steps_std)}" if s.steps_mean is not None else "-"
        reached = f"{s.robots_reached}/{s.robots_total}" if s.measure == "goal" and s.finished else "-"
        trunc = str(s.truncated_logs) + (f" ({s.recomputed} recomputed)" if s.recomputed else "")
        runs = f"{s.runs} (+{s.duplicates} repeated, counted once)" if s.duplicates else str(s.runs)
        lines.append(
            f"{_group(s.scenario, s.policy, s.variant)} {runs} | {s.failed_runs} | {s.successes} | "
            f"{_rate(s.success_rate)} | {ms} | {ci} | {reached} | {s.robots_lost} | {trunc} |"
        )
    return head + "\n".join(lines) + "\n"


def markdown_pairwise(rows: Sequence[PairwiseRow]) -> str:
    """The pairwise tests as a Markdown table."""
    head = (
        "| scenario | policy | variant | against | n | n ref | median | median ref | U | p (steps) "
        "| successes | successes ref | p (success, Fisher) | p (robots reached) |\n"
        "| --- | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
    )
    lines = [
        f"{_group(p.scenario, p.policy, p.variant)} {_text(p.reference)} | {p.n} | {p.n_reference} | "
        f"{_fmt(p.median, 1)} | {_fmt(p.median_reference, 1)} | {_fmt(p.u, 1)} | "
        f"{_fmt(p.p_value, 4)}{' (' + p.method + ')' if p.method else ''} | {p.success} | "
        f"{p.success_reference} | {_fmt(p.success_p, 4)} | {_fmt(p.p_reached, 4)} |"
        for p in rows
    ]
    return head + "\n".join(lines) + "\n"


def markdown_runs(runs: Sequence[RunRow]) -> str:
    """One line per run: the per-run table (a failed run says why)."""
    head = (
        "| scenario | policy | variant | seed | success | steps | robots reached | final coverage | result from "
        "| failed | truncated | bad payloads | log |\n"
        "| --- | --- | --- | ---: | --- | ---: | --- | ---: | --- | --- | --- | ---: | --- |\n"
    )
    lines = []
    for r in sorted(runs, key=lambda r: (*sort_key(r.key), r.seed)):
        reached = r.reached if r.measure == "goal" else "-"
        failed = _text(r.failure) if r.failure is not None else "no"
        lines.append(
            f"{_group(r.scenario, r.policy, r.variant)} {r.seed} | {'yes' if r.success else 'no'} | "
            f"{r.steps if r.steps is not None else '-'} | {reached} | {r.final_coverage:.3f} | {r.result_source} | "
            f"{failed} | {'yes' if r.truncated else 'no'} | {r.bad_payloads} | {_text(Path(r.path).name)} |"
        )
    return head + "\n".join(lines) + "\n"


def markdown_groups(runs: Sequence[RunRow]) -> str:
    """Mixed runs split by group: per (scenario, policy map, variant, group), its robots and how many
    reached the goal area over the finished runs, and their median step ("-" in a coverage run:
    coverage is the swarm's); "" if no run is mixed."""
    cells: dict[tuple[str, str, str, str, str], list[tuple[int, list[int]]]] = {}
    coverage = {(r.scenario, r.policy, r.variant) for r in runs if r.measure == "coverage"}
    for r in runs:
        if not r.counted:  # failed, or a repeat of a log counted already
            continue
        for g in r.groups:
            got = [r.robot_steps[i] for i in g.ids if i in r.robot_steps]
            cells.setdefault((r.scenario, r.policy, r.variant, g.name, g.policy), []).append((len(g.ids), got))
    if not cells:
        return ""
    head = (
        "| scenario | policy map | variant | group | policy | runs | robots reached | median step |\n"
        "| --- | --- | --- | --- | --- | ---: | ---: | ---: |\n"
    )
    lines = []
    for (scenario, label, variant, name, policy), parts in sorted(cells.items()):
        steps = sorted(s for _, got in parts for s in got)
        total = sum(n for n, _ in parts)
        reached, median = f"{len(steps)}/{total}", _fmt(_median(steps), 1)
        if (scenario, label, variant) in coverage:
            reached, median = "-", "-"
        lines.append(
            f"{_group(scenario, label, variant)} {_text(name)} | {_text(policy)} | "
            f"{len(parts)} | {reached} | {median} |"
        )
    return head + "\n".join(lines) + "\n"


def _median(values: Sequence[int]) -> float | None:
    if not values:
        return None
    mid = len(values) // 2
    return float(values[mid]) if len(values) % 2 else (values[mid - 1] + values[mid]) / 2.0


SUMMARY_CSV_COLUMNS = (
    "scenario",
    "policy",
    "variant",
    "measure",
    "robots",
    "runs",
    "duplicates",
    "successes",
    "success_rate",
    "steps_mean",
    "steps_std",
    "steps_ci95_low",
    "steps_ci95_high",
    "steps_median",
    "robots_reached",
    "robots_total",
    "robots_lost",
    "failed_runs",
    "truncated_logs",
    "recomputed",
    "bad_payloads",
    "final_coverage_mean",
)


def summary_csv(summary: Sequence[SummaryRow]) -> str:
    """The summary as CSV (CI split in two columns; empty cells for None)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SUMMARY_CSV_COLUMNS)
    for s in summary:
        d = s.as_dict()
        ci = s.steps_ci95 or (None, None)
        d["steps_ci95_low"], d["steps_ci95_high"] = ci
        w.writerow(["" if d[c] is None else d[c] for c in SUMMARY_CSV_COLUMNS])
    return buf.getvalue()


def runs_csv(runs: Sequence[RunRow]) -> str:
    """The per-run table as CSV (`robot_steps` and `overrides` as JSON)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = [f.name for f in dataclasses.fields(RunRow)]
    w.writerow(cols)
    for r in runs:
        d = dataclasses.asdict(r)
        d["robot_steps"] = json.dumps({str(k): v for k, v in r.robot_steps.items()})
        d["overrides"] = json.dumps(list(r.overrides))
        d["groups"] = json.dumps([{"name": g.name, "ids": list(g.ids), "policy": g.policy} for g in r.groups])
        w.writerow(["" if d[c] is None else d[c] for c in cols])
    return buf.getvalue()


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def to_json(rows: Sequence[SummaryRow] | Sequence[PairwiseRow]) -> str:
    """Rows as a JSON list of objects (non-finite numbers as null)."""
    return json.dumps([_json_safe(r.as_dict()) for r in rows], indent=2) + "\n"
