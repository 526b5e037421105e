"""The fine-tuning recipe (experiments/finetune_skill.py) and its notebook run with small settings."""

import sys
from pathlib import Path

import nbformat
import pytest
import torch
from nbclient import NotebookClient

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import finetune_skill as ft  # noqa: E402


def test_finetune_lowers_the_training_error_and_keeps_quaternions_unit():
    from gtn_torch.skills import TPHSMM, make_reaching_dataset

    torch.set_num_threads(1)
    ds = make_reaching_dataset(n_demos=2, branches=("top",), n_test=1, T=50, components_per_branch=4, seed=0)
    model = TPHSMM.fit(ds.demos, ds.spec, ds.manifold)
    module = ft.SkillFineTuner(model, ds.demos, covariances=True, lr=3e-3)
    opt = module.configure_optimizers()
    losses = []
    for _ in range(6):
        opt.zero_grad()
        loss = torch.stack([module.loss(i) for i in range(len(ds.demos))]).mean()
        loss.backward()
        opt.step()
        module.on_train_batch_end(None, None, 0)
        losses.append(float(loss))
    assert losses[-1] < 0.7 * losses[0], losses
    assert (model.mu[..., 3:7].norm(dim=-1) - 1).abs().max() < 1e-12


@pytest.mark.slow
def test_finetune_notebook(tmp_path, monkeypatch):
    monkeypatch.setenv("GTN_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(Path(__file__).resolve().parents[1] / "notebooks" / "04_finetune_a_skill.ipynb", as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    text = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "held-out mean position error" in text and "quaternion means on S^3: True" in text
    assert "finite: False" not in text
