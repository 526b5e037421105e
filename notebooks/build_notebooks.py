"""Writes notebooks 01-03 of this folder; ``--execute`` also runs them with small settings and stores
their outputs (what a visitor of the repository sees).

    PYTHONPATH=$PWD python notebooks/build_notebooks.py --execute

Edit the cells here, not in the .ipynb files. Notebook 02 needs the bin-sorting demonstrations
(recorded on first use into ``$GTN_CACHE``, default ``data_cache/``).
"""

import argparse
import os
import sys
from pathlib import Path

import nbformat as nbf

out = Path(__file__).resolve().parent
ROOT = out.parent


def nb(cells):
    n = nbf.v4.new_notebook()
    n.cells = [nbf.v4.new_markdown_cell(c[1]) if c[0] == "md" else nbf.v4.new_code_cell(c[1]) for c in cells]
    n.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return n


learn = nb(
    [
        (
            "md",
            "# Learn a skill from demonstrations and reproduce it in a new situation\n\nSix demonstrations of a reaching skill with two branches (from the top, from the side), each defined relative to a start frame and an object frame. We learn a TP-HSMM with one left-to-right chain per branch and retrieve trajectories for held-out frame pairs (product of Gaussians, explicit-duration Viterbi, LQR).",
        ),
        (
            "code",
            "import os, torch\nimport matplotlib.pyplot as plt\nfrom gtn_torch.skills.synthetic import make_reaching_dataset\nfrom gtn_torch.skills.tp_hsmm import TPHSMM\nfrom gtn_torch.skills.retrieval import retrieve\ntorch.set_num_threads(1)\nSMALL = os.environ.get('GTN_NOTEBOOK_SMALL') == '1'\ndata = make_reaching_dataset(n_demos=6, n_test=2 if SMALL else 4, seed=0)\nprint(data.spec, len(data.demos), 'demos of', data.demos[0].n_steps, 'steps')",
        ),
        (
            "code",
            "model = TPHSMM.fit(data.demos, data.spec, data.manifold)\nprint('EM iterations:', model.fit_info['n_iter'], 'final log-likelihood:', round(model.fit_info['loglik'][-1], 1))\nprint('mean durations [steps] of branch', model.branches[0], model.duration_mean(0).round().tolist())",
        ),
        (
            "md",
            "## Reproduction for new frames\nEach panel: the ground-truth motion for a held-out start/object pair (grey), the retrieved reference (colour) and the component means (dots).",
        ),
        (
            "code",
            "fig = plt.figure(figsize=(10, 4))\nerrors = []\nfor i, (frames, branch, truth) in enumerate(zip(data.test_frames, data.test_branches, data.test_trajectories)):\n    r = retrieve(model, branch, frames, truth[0])\n    ax = fig.add_subplot(1, len(data.test_frames), i + 1, projection='3d')\n    ax.plot(*truth[:, :3].T, color='grey', label='ground truth')\n    ax.plot(*r.observations[:, :3].T, label=f'retrieved ({branch})')\n    ax.scatter(*r.mu[:, :3].T, s=10)\n    ax.set_title(f'held-out pair {i}'); ax.legend(fontsize=6)\n    errors.append(torch.cdist(truth[:, :3], r.observations[:, :3]).min(1).values.mean().item())\nplt.tight_layout(); plt.show()\nprint('mean path deviation [mm]:', [round(1e3 * e, 1) for e in errors])",
        ),
    ]
)

teach = nb(
    [
        (
            "md",
            "# Teach a task network with the simulated operator and inspect its selectors\n\nBin sorting on the MuJoCo Panda. The scripted skills execute (`executor='expert'`) so that this notebook shows the coordination alone; switch to `'learned'` for the paper's full system.",
        ),
        (
            "code",
            "import os, torch\nimport matplotlib.pyplot as plt\nfrom gtn_torch.backends.mujoco.apps import make_application\nfrom gtn_torch.coordination import CoordinatorConfig, SimulatedOperator\nfrom gtn_torch.features.factories import edge_feature, relative_frame_chain\nfrom gtn_torch.pipeline import SkillExecutor, build_coordinator, logistic_selector_factory, prepare_demonstrations, start_states_by_skill\nfrom gtn_torch.loops.figures import branch_selector_regions\n%matplotlib inline\ntorch.set_num_threads(1)\nSMALL = os.environ.get('GTN_NOTEBOOK_SMALL') == '1'\nCACHE = os.environ.get('GTN_CACHE', 'data_cache')\napp = make_application('bin_sorting')\ndemos, path = prepare_demonstrations(app, CACHE, demos_per_branch=1 if SMALL else 2)\nprint(len(demos), 'demonstrations from', path)",
        ),
        (
            "code",
            "backend = app.make_backend()\ncoordinator = build_coordinator(\n    app, demos, SkillExecutor(backend, app, kind='expert'), SimulatedOperator(app),\n    relative_frame_chain(app.skills, app.fact_schema), edge_feature(app.skills, app.fact_schema),\n    logistic_selector_factory(l2=0.3), edge_selector_params={'l2': 0.3}, config=CoordinatorConfig(novelty_threshold=3.0))\nresults = []\nfor episode in range(4 if SMALL else 12):\n    instance = app.sample_instance(episode)\n    results.append(coordinator.run_episode(backend.reset(instance), instance.goal, episode))\n    r = results[-1]\n    print(episode + 1, 'solved' if r.success else r.reason, 'inputs:', r.network_queries, '+', r.branch_queries, [s for s, _ in r.plan])",
        ),
        (
            "code",
            "fig, axes = plt.subplots(1, 2, figsize=(11, 4))\naxes[0].bar(range(1, len(results) + 1), [r.network_queries for r in results], label='network')\naxes[0].bar(range(1, len(results) + 1), [r.branch_queries for r in results], bottom=[r.network_queries for r in results], label='branch')\naxes[0].set_xlabel('execution'); axes[0].set_ylabel('human inputs'); axes[0].legend()\ncoordinator.gtn.draw(axes[1])\nplt.tight_layout(); plt.show()",
        ),
        ("md", "## Decision regions of the pick selector over the box position (like the paper's Fig. 7)"),
        (
            "code",
            "fig = branch_selector_regions(coordinator, start_states_by_skill(demos), skill='pick_bin')\nplt.show()\nprint(coordinator.gtn.to_dot())",
        ),
    ]
)

sweep = nb(
    [
        (
            "md",
            "# Analyse a sweep\n\nTable I with 95% intervals over seeds and Fig. 8 beside the paper's numbers. By default this reads the results committed in `docs/results/` (`table1.json`: report seeds, autonomous test phase, 2-core CPU); with `GTN_SWEEP_DIR` set to a sweep's output (`python experiments/run.py experiment=table1`) it builds them from that sweep's `summary.json` files.",
        ),
        (
            "code",
            "import json, os\nfrom pathlib import Path\nimport matplotlib.pyplot as plt\nfrom IPython.display import Image, Markdown, display\nimport gtn_torch\nfrom gtn_torch.reporting import markdown_from_results, report\nROOT = Path(gtn_torch.__file__).resolve().parents[1]\nSWEEP = os.environ.get('GTN_SWEEP_DIR')\nif SWEEP:\n    results = report(Path(SWEEP))\n    fig8 = Path(SWEEP) / 'fig8.png'\nelse:\n    RESULTS = ROOT / 'docs' / 'results'\n    results = json.loads((RESULTS / 'table1.json').read_text())\n    fig8 = RESULTS / 'fig8.png'\n    print('reading docs/results/table1.json')\ndisplay(Markdown(markdown_from_results(results)))",
        ),
        ("code", "display(Image(filename=str(fig8)))"),
        (
            "code",
            "entries = results['entries']\nfor e in entries:\n    m = e['metrics']\n    print((e['task'], e['method']), 'seeds', e['seeds'][0], '...', e['seeds'][-1], 'autonomous success', round(m['test_autonomous_success']['mean'], 2), 'inputs', m['human_inputs']['mean'])\nfig, axes = plt.subplots(1, 2, figsize=(10, 3.5))\nfor ax, task in zip(axes, sorted({e['task'] for e in entries})):\n    sub = [e for e in entries if e['task'] == task]\n    metric = [e['metrics']['test_autonomous_success'] for e in sub]\n    ax.bar([e['method'].upper() for e in sub], [m['mean'] for m in metric], yerr=[m['ci95'] or 0 for m in metric], capsize=3)\n    ax.set_title(f'{task}: autonomous task success (95% CI)', fontsize=9); ax.set_ylim(0, 1)\nplt.tight_layout(); plt.show()",
        ),
    ]
)


sys.path.insert(0, str(out))
from build_finetune_notebook import build as finetune  # noqa: E402 - notebook 04 has its own builder

NOTEBOOKS = (
    ("01_learn_a_skill", learn),
    ("02_teach_a_network", teach),
    ("03_analyse_a_sweep", sweep),
    ("04_finetune_a_skill", finetune()),
)


def execute(path: Path) -> None:
    """Run a notebook top to bottom in a fresh kernel with small settings and store its outputs."""
    from nbclient import NotebookClient

    os.environ["GTN_NOTEBOOK_SMALL"] = "1"
    os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    os.environ.pop("MPLBACKEND", None)  # the kernel's inline backend stores the figures
    os.environ.pop("GTN_SWEEP_DIR", None)
    notebook = nbf.read(path, as_version=4)
    NotebookClient(notebook, timeout=1200, kernel_name="python3", resources={"metadata": {"path": str(out)}}).execute()
    nbf.write(notebook, path)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--execute", action="store_true", help="run the notebooks and store their outputs")
    parser.add_argument("names", nargs="*", help="only these notebooks (e.g. 02_teach_a_network)")
    args = parser.parse_args()
    for name, n in NOTEBOOKS:
        if args.names and name not in args.names:
            continue
        nbf.write(n, out / f"{name}.ipynb")
        if args.execute:
            print("executing", name, file=sys.stderr)
            execute(out / f"{name}.ipynb")
    print("ok")
