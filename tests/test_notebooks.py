"""The notebooks run top to bottom with small settings."""

from __future__ import annotations

import json
import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def run_notebook(name: str, env: dict[str, str], cwd: Path) -> nbformat.NotebookNode:
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    old = dict(os.environ)
    os.environ.update(env)
    try:
        NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}).execute()
    finally:
        os.environ.clear()
        os.environ.update(old)
    return nb


def outputs_text(nb) -> str:
    return "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))


def test_learn_a_skill_notebook(tmp_path):
    nb = run_notebook("01_learn_a_skill.ipynb", {"GTN_NOTEBOOK_SMALL": "1", "MPLBACKEND": "Agg"}, tmp_path)
    assert "mean path deviation [mm]" in outputs_text(nb)


def test_teach_a_network_notebook(tmp_path, demo_cache):
    env = {"GTN_NOTEBOOK_SMALL": "1", "GTN_CACHE": str(demo_cache), "MPLBACKEND": "Agg"}
    nb = run_notebook("02_teach_a_network.ipynb", env, tmp_path)
    text = outputs_text(nb)
    assert "solved" in text and "digraph" in text


def test_analyse_a_sweep_notebook(tmp_path):
    from test_reporting import _summary

    for seed in range(2):
        d = tmp_path / "sweep" / "assembly" / "gtn" / f"seed{seed}"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps(_summary("assembly", "gtn", seed, [6, 4, 1, 0])))
    nb = run_notebook(
        "03_analyse_a_sweep.ipynb", {"GTN_SWEEP_DIR": str(tmp_path / "sweep"), "MPLBACKEND": "Agg"}, tmp_path
    )
    assert "('assembly', 'gtn')" in outputs_text(nb)
    assert (tmp_path / "sweep" / "fig8.png").exists()


def test_analyse_notebook_reads_the_committed_results_by_default(tmp_path):
    nb = run_notebook("03_analyse_a_sweep.ipynb", {"MPLBACKEND": "Agg"}, tmp_path)
    text = outputs_text(nb)
    assert "reading docs/results/table1.json" in text and "('bin_sorting', 'gtn')" in text


@pytest.mark.parametrize("name", sorted(p.name for p in NOTEBOOKS.glob("*.ipynb")))
def test_notebooks_are_stored_with_outputs_and_a_figure(name):
    """A visitor sees results without running anything (python notebooks/build_notebooks.py --execute)."""
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.get("execution_count") for c in code), "not executed"
    outputs = [o for c in code for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "no figure stored"
