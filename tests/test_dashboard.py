"""Dashboards: per-node confidence series, query-reason counts, layout, hparams; the layered network figure."""

from __future__ import annotations

import itertools
import math
import re

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402
from test_coordinator import ToyApp  # noqa: E402
from test_gtn import expert_plan, make_gtn  # noqa: E402
from torch.utils.tensorboard import SummaryWriter  # noqa: E402

from gtn_torch.coordination import START, STOP  # noqa: E402
from gtn_torch.coordination.coordinator import EpisodeResult, StepRecord  # noqa: E402
from gtn_torch.loops import dashboard  # noqa: E402


def step(i, node, skill, branch, ec, bc, er, br, eq=False, bq=False, ew=False, bw=False) -> StepRecord:
    return StepRecord(i, node, skill, branch, ec, bc, er, br, math.nan, math.nan, eq, bq,
                      edge_would_ask=ew, branch_would_ask=bw)


def train_result() -> EpisodeResult:
    steps = [
        step(0, START, "pick", "lying", 0.0, 0.55, "no_edges", "low_confidence", eq=True, bq=True),
        step(1, "pick", "translate", "default", 0.91, 1.0, "confident", "single_branch"),
        step(2, "translate", "pick", "standing", 0.62, 0.97, "low_confidence", "no_progress", eq=True, bq=True),
        step(3, "pick", "drop", "from_top", 0.83, 0.40, "novel", "low_confidence", eq=True, bq=True),
        step(4, "drop", STOP, None, 0.95, 1.0, "confident", None),
    ]
    return EpisodeResult(0, True, "stop", False, steps, network_queries=3, branch_queries=3)


def test_confidences_per_node_are_the_lowest_decision_and_no_decision_is_absent():
    edges, branches = dashboard.node_confidences(train_result())
    assert edges == {"pick": 0.83, "translate": 0.62, "drop": 0.95}  # start had no edges: absent
    assert branches == {"pick": 0.55, "drop": 0.40}  # translate is single-branch; the stop step has none


def read(logdir):
    acc = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}


def test_log_episode_writes_series_counts_and_keeps_phases_apart(tmp_path):
    w = SummaryWriter(str(tmp_path))
    dashboard.write_layout(w, 0.8, 0.8)
    r = train_result()
    dashboard.log_episode(w, r, "train", 0, bounds=(0.8, 0.7))
    dashboard.log_episode(w, r, "train", 1)
    test = EpisodeResult(0, False, "max_steps", True, [
        step(0, START, "pick", "lying", 0.70, 0.9, "low_confidence", "confident", ew=True),
    ], would_ask_network=1)
    dashboard.log_episode(w, test, "test", 0)
    w.close()
    s = read(tmp_path)
    assert s["confidence/pick"] == [(0, pytest.approx(0.83)), (1, pytest.approx(0.83))]
    assert "confidence/start" not in s  # no edges: no decision, not a 0
    assert s["confidence/branch/pick"][0][1] == pytest.approx(0.55)
    assert s["confidence/bound_edge"] == [(0, pytest.approx(0.8))]
    assert s["confidence/branch/bound_branch"] == [(0, pytest.approx(0.7))]
    # cumulative per node and reason, brute-force counted from the step records
    for key in ("start/no_edges", "translate/low_confidence", "pick/novel", "branch/pick/low_confidence",
                "branch/pick/no_progress"):
        node_part = key.split("/")
        n = sum(
            1 for st in r.steps
            if (node_part[0] == "branch" and st.branch_queried and st.skill == node_part[1]
                and st.branch_reason == node_part[2])
            or (node_part[0] != "branch" and st.edge_queried and st.node == node_part[0]
                and st.edge_reason == node_part[1])
        )
        assert s[f"queries/{key}"] == [(0, float(n)), (1, float(2 * n))], key
    assert s["test_confidence/start"] == [(0, pytest.approx(0.70))]
    assert s["test_would_ask/start/low_confidence"] == [(0, 1.0)]
    assert s["test/would_ask"] == [(0, 1.0)]
    assert "test_confidence/pick" not in s and not any(t.startswith("queries/") and "test" in t for t in s)
    assert s["train/inputs_network"][0][1] == 3 and s["train/inputs_total"][0][1] == 6
    assert s["train/lowest_confidence"][0][1] == pytest.approx(0.40)


def test_layout_never_puts_a_count_beside_a_confidence():
    tags = [
        "confidence/start", "confidence/branch/pick", "confidence/bound_edge", "queries/start/novel",
        "queries/branch/pick/novel", "train/inputs_network", "train/inputs_branch", "train/inputs_total",
        "train/corrections", "train/success", "train/steps", "train/confident_wrong", "time/refit_ms_max",
        "test_confidence/pick", "test_confidence/branch/pick", "test_would_ask/pick/novel",
        "test/would_ask", "test/success", "time/decision_ms",
    ]
    layout = dashboard._layout("bound")
    for group in layout.values():
        for title, (_, regexes) in group.items():
            hits = {t for t in tags for rx in regexes if re.search(rx, t)}
            assert hits, title
            kinds = {"confidence" in t for t in hits}
            assert len(kinds) == 1, (title, hits)  # confidences and counts never share a y-axis
            phases = {t.startswith(("test", "test_")) for t in hits}
            assert len(phases) == 1, (title, hits)  # train and test never share a chart


def test_hparams_and_final_metrics():
    flat = {"coordinator.rho_edge": 0.8, "coordinator.rho_branch": 0.7, "loop.n_train": 20,
            "skills.demos_per_branch": 2, "coordinator.novelty_threshold": None, "other": 1, "task": "assembly"}
    hp = dashboard.hparams_from_config(flat)
    assert hp == {"task": "assembly", "rho_edge": 0.8, "rho_branch": 0.7, "n_train": 20,
                  "demos_per_branch": 2, "novelty_threshold": "none"}
    fm = dashboard.final_metrics(
        {"test_autonomous_success": 0.9, "decision_ms": float("nan"), "blocks": [], "wall_s": 3}
    )
    assert fm == {"final/test_autonomous_success": 0.9}


def longest_path_layers(gtn):
    """Brute force: the longest simple path from start to each node over the acyclic part."""
    edges = set(gtn.edge_list())
    best = {START: 0}
    nodes = [n for n in gtn.nodes if n not in (START,)]
    for k in range(1, len(nodes) + 1):
        for path in itertools.permutations(nodes, k):
            seq = (START, *path)
            if all((a, b) in edges for a, b in itertools.pairwise(seq)):
                best[seq[-1]] = max(best.get(seq[-1], 0), k)
    return best


def test_network_layers_are_longest_paths_and_nodes_do_not_overlap(tmp_path):
    app = ToyApp()
    gtn = make_gtn(app)
    for seed in range(8):
        gtn.learn_from_plan(expert_plan(app, seed)[0])
    layers = gtn.layers()
    brute = longest_path_layers(gtn)
    for n, k in brute.items():
        if n != STOP:
            assert layers[n] == k, n
    assert layers[STOP] == max(v for n, v in layers.items() if n != STOP) + 1
    fig = gtn.draw()
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    boxes = [t.get_bbox_patch().get_window_extent(renderer) for t in ax.texts if t.get_text() in gtn.nodes]
    assert len(boxes) == len(gtn.nodes)
    for a, b in itertools.combinations(boxes, 2):
        assert not a.overlaps(b)
    edge_labels = [t.get_text() for t in ax.texts if t.get_text() and t.get_text() not in gtn.nodes]
    assert sorted(edge_labels) == sorted(str(gtn.selectors[u].y.count(v)) for u, v in gtn.edge_list())
    plt.close(fig)


def test_hparams_reach_the_event_file_through_the_lightning_logger(tmp_path):
    from lightning.fabric.loggers import TensorBoardLogger
    from tensorboard.plugins.hparams import plugin_data_pb2

    flat = {"coordinator.rho_edge": 0.8, "coordinator.rho_branch": 0.8, "loop.n_train": 8,
            "skills.demos_per_branch": 2, "coordinator.novelty_threshold": 3.0, "method": "gtn"}
    logger = TensorBoardLogger(root_dir=str(tmp_path), name="online", version=0, default_hp_metric=False)
    logger.log_hyperparams(dashboard.hparams_from_config(flat),
                           metrics=dashboard.final_metrics({"test_autonomous_success": 1.0, "human_inputs": 22}))
    logger.finalize("success")
    acc = EventAccumulator(logger.log_dir, size_guidance={"tensors": 0})
    acc.Reload()
    content = acc.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    info = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info
    assert set(info.hparams) == {"rho_edge", "rho_branch", "n_train", "demos_per_branch", "novelty_threshold", "method"}
    assert info.hparams["rho_edge"].number_value == pytest.approx(0.8)
    assert set(read(logger.log_dir)) == {"final/test_autonomous_success", "final/human_inputs"}
