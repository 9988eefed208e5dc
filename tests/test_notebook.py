"""examples/analysis.ipynb runs, in a real kernel, on the runs.parquet of a small real sweep."""

from __future__ import annotations

import base64
from pathlib import Path

import nbformat
import pytest
from _analysis_logs import spec
from nbclient import NotebookClient

from pvfh_swarm.analysis.cli import analyze
from pvfh_swarm.orchestrator.inproc import run_logged

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "analysis.ipynb"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.mark.usefixtures("no_leftover_processes")
@pytest.mark.timeout(180)
def test_the_notebook_redraws_the_success_rates_of_a_small_sweep(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    for policy in ("pvfh", "stress"):
        for seed in (1, 2, 3):
            run = spec("sim1", policy, seed, 60)
            run_logged(run, logs / f"{run.run_id}.mcap")
    result = analyze([logs], tmp_path / "out", figures=False, parquet=True)
    figure = tmp_path / "success.png"
    monkeypatch.setenv("PVFH_RUNS_PARQUET", str(tmp_path / "out" / "runs.parquet"))
    monkeypatch.setenv("PVFH_FIGURE", str(figure))

    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()

    text = "".join(o.get("text", "") for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs)
    assert "6 runs, 0 failed" in text
    for s in result.summary:  # the notebook's counts are the analyser's
        assert f"sim1 {s.policy} {s.variant or '-'}: {s.successes}/{s.finished} = " in text
    images = [
        base64.b64decode(o["data"]["image/png"])
        for cell in nb.cells
        if cell.cell_type == "code"
        for o in cell.outputs
        if o.output_type == "display_data" and "image/png" in o.get("data", {})
    ]
    assert len(images) == 1 and images[0].startswith(PNG_MAGIC)
    assert figure.read_bytes().startswith(PNG_MAGIC)
