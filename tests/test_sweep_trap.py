"""docs/RESULTS.md's trap study is what `pvfh-experiment sweep experiments/trap.toml` writes.

The whole study takes minutes, so it is checked in two links: the committed
section is exactly the report text computed from the committed runs.parquet, and
a sample of the study's jobs, run again here, gives the results that file holds
(the runs are deterministic: same seeds, same results).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from pvfh_swarm.experiments.executors import RunOptions, SerialExecutor
from pvfh_swarm.experiments.jobs import spec_jobs
from pvfh_swarm.experiments.report import runs_from_parquet, study_sections
from pvfh_swarm.experiments.spec import load_spec

pq = pytest.importorskip("pyarrow.parquet")

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "RESULTS.md"
STUDY = ROOT / "docs" / "results" / "trap"
BEGIN, END = "<!-- trap-study:begin -->", "<!-- trap-study:end -->"


def committed_section() -> str:
    text = RESULTS.read_text(encoding="utf-8")
    assert BEGIN in text and END in text, "docs/RESULTS.md has no trap-study block"
    return text.split(BEGIN, 1)[1].split(END, 1)[0].strip("\n")


def as_in_results(lines: list[str]) -> str:
    """REPORT.md's body as docs/RESULTS.md holds it: headings one level down, figures under results/trap/."""
    out = []
    for line in lines:
        line = ("#" + line) if line.startswith("#") else line
        out.append(line.replace("](fig_", "](results/trap/fig_"))
    return "\n".join(out).strip("\n")


def test_the_committed_section_is_the_report_of_the_committed_runs(tmp_path: Path) -> None:
    spec = load_spec("trap")
    runs = runs_from_parquet(STUDY / "runs.parquet", spec.keys)
    assert len(runs) == len(spec_jobs(spec))
    lines, _ = study_sections(spec, runs, tmp_path, figures=True)
    assert as_in_results(lines) == committed_section()
    for link in (ln for ln in lines if ln.startswith("![")):
        assert (STUDY / link.split("](", 1)[1].rstrip(")")).is_file()


@pytest.mark.timeout(120)
def test_the_studys_runs_are_what_its_jobs_give_now(tmp_path: Path) -> None:
    spec = load_spec("trap")
    jobs = spec_jobs(spec)
    sample = jobs[:: len(jobs) // 8][:8]
    rows = {Path(r["path"]).stem: r for r in pq.read_table(STUDY / "runs.parquet").to_pylist()}
    for out in SerialExecutor().run(sample, tmp_path, RunOptions(inproc=True)):
        assert out.result is not None, out.error
        row = rows[out.job.name]
        got = (out.result.success, out.result.steps, out.result.steps_run, round(out.result.final_coverage, 12))
        assert got == (row["success"], row["steps"], row["steps_run"], round(row["final_coverage"], 12)), out.job.name
