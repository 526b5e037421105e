"""Writes notebooks/04_finetune_a_skill.ipynb (edit here, then run: python notebooks/build_finetune_notebook.py).

Kept apart from build_notebooks.py (notebooks 01-03) so the two can change independently.
"""

from pathlib import Path

import nbformat as nbf

out = Path(__file__).resolve().parent

CELLS = [
    (
        "md",
        "# Fine-tune a learned skill by backpropagation through retrieval\n\n"
        "EM learns a TP-HSMM from a few synthetic reaching demos. Retrieval (product of Gaussians on "
        "R^3 x S^3, Viterbi, LQR) is differentiable in the model's means, its covariances' Cholesky factors and "
        "the frame poses, so a Lightning `Trainer` can refine the Gaussians to reproduce the demos: each demo is "
        "retrieved along its own (fixed) Viterbi path and compared with it step by step. Quaternion means are "
        "re-projected onto S^3 after every Adam step. A validation set picks the best step; the held-out error "
        "is measured on frame pairs used for neither (recipe: `experiments/finetune_skill.py`).",
    ),
    (
        "code",
        "import os, sys, torch\n"
        "from pathlib import Path\n"
        "import matplotlib.pyplot as plt\n"
        "import gtn_torch\n"
        "sys.path.insert(0, str(Path(gtn_torch.__file__).resolve().parents[1] / 'experiments'))\n"
        "import finetune_skill as ft\n"
        "from gtn_torch.skills import TPHSMM, make_reaching_dataset, retrieve\n"
        "torch.set_num_threads(1)\n"
        "SMALL = os.environ.get('GTN_NOTEBOOK_SMALL') == '1'\n"
        "T, STEPS, N_TEST = (60, 3, 2) if SMALL else (100, 15, 4)\n"
        "data = make_reaching_dataset(n_demos=4, n_test=N_TEST, T=T, seed=0)\n"
        "val = make_reaching_dataset(n_demos=2, n_test=N_TEST, T=T, seed=1000)\n"
        "model = TPHSMM.fit(data.demos, data.spec, data.manifold)\n"
        "print(model)\n"
        "print('parameters:', [(n, tuple(p.shape)) for n, p in model.named_parameters()])",
    ),
    (
        "md",
        "## Gradients reach the means, the covariances and the frames\n"
        "One retrieval's squared distance to where it should end, differentiated with respect to everything.",
    ),
    (
        "code",
        "m = TPHSMM.fit(data.demos, data.spec, data.manifold)\n"
        "m.mu.requires_grad_(True); m.raw_chol.requires_grad_(True)\n"
        "frames = data.test_frames[0].clone().requires_grad_(True)\n"
        "truth = data.test_trajectories[0]\n"
        "r = retrieve(m, data.test_branches[0], frames, truth[0], n_steps=truth.shape[0], **ft.RETRIEVAL)\n"
        "(r.observations[-1, :3] - truth[-1, :3]).square().sum().backward()\n"
        "for name, g in [('mu', m.mu.grad), ('raw_chol', m.raw_chol.grad), ('frame poses', frames.grad)]:\n"
        "    print(f'{name:12s} |grad| max {g.abs().max().item():.3g}, finite: {bool(torch.isfinite(g).all())}')",
    ),
    ("md", "## Fine-tune with Lightning and compare the held-out error"),
    (
        "code",
        "before = ft.held_out_error(model, data)\n"
        "tuned = ft.finetune(model, data.demos, val, steps=STEPS)\n"
        "after = ft.held_out_error(tuned, data)\n"
        "print(f\"held-out mean position error: {before['pos_cm']:.2f} cm -> {after['pos_cm']:.2f} cm\")\n"
        "print(f\"held-out final orientation error: {before['final_deg']:.2f} deg -> {after['final_deg']:.2f} deg\")\n"
        "print('quaternion means on S^3:', float((tuned.mu[..., 3:7].norm(dim=-1) - 1).abs().max()) < 1e-12)",
    ),
    (
        "code",
        "fig = plt.figure(figsize=(10, 4))\n"
        "for i, (f, b, gt) in enumerate(zip(data.test_frames, data.test_branches, data.test_trajectories)):\n"
        "    ax = fig.add_subplot(1, len(data.test_frames), i + 1, projection='3d')\n"
        "    ax.plot(*gt[:, :3].T, color='grey', label='ground truth')\n"
        "    for name, mdl in [('EM', model), ('fine-tuned', tuned)]:\n"
        "        obs = retrieve(mdl, b, f, gt[0], n_steps=gt.shape[0], **ft.RETRIEVAL).observations\n"
        "        ax.plot(*obs[:, :3].T, label=name)\n"
        "    ax.set_title(f'held-out pair {i} ({b})'); ax.legend(fontsize=6)\n"
        "plt.tight_layout(); plt.show()",
    ),
]


def build() -> nbf.NotebookNode:
    n = nbf.v4.new_notebook()
    n.cells = [nbf.v4.new_markdown_cell(c[1]) if c[0] == "md" else nbf.v4.new_code_cell(c[1]) for c in CELLS]
    n.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return n


if __name__ == "__main__":
    nbf.write(build(), out / "04_finetune_a_skill.ipynb")
