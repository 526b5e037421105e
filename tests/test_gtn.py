"""Geometric task network: learning from complete plans, prediction, display, persistence."""

from __future__ import annotations

import json

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from test_coordinator import ToyApp  # noqa: E402

from gtn_torch.coordination import START, STOP, GeometricTaskNetwork  # noqa: E402
from gtn_torch.errors import GtnInputError, ModelFormatError  # noqa: E402
from gtn_torch.features import EdgeFeature  # noqa: E402


def expert_plan(app: ToyApp, seed: int, **kw) -> list:
    """``[start, s_0, a_0, s_1, ..., s_G, stop]`` by running the expert in the toy world."""
    inst = app.sample_instance(seed, **kw)
    plan, s = [START, inst.initial], inst.initial
    while (d := app.expert_decision(s, inst.goal)) is not None:
        s = app.execute(*d, s).final_state
        plan += [d[0], s]
    return [*plan, STOP], inst


def make_gtn(app: ToyApp) -> GeometricTaskNetwork:
    return GeometricTaskNetwork(
        EdgeFeature.for_skills(app.skills, start_objects=app.objects, facts=app.fact_schema)
    )


def test_learn_from_plans_gives_exactly_the_plan_edges_and_samples():
    app = ToyApp()
    gtn = make_gtn(app)
    plans = [expert_plan(app, seed)[0] for seed in range(12)]
    expected_edges, expected_samples = set(), {}
    for plan in plans:
        nodes, states = plan[0::2], plan[1::2]
        for n in range(len(states)):
            expected_edges.add((nodes[n], nodes[n + 1]))
            h = gtn.feature(states[n], nodes[n], states[-1])  # h(s_{n+1}, s_G) for node a_n
            expected_samples.setdefault(nodes[n], []).append((h, nodes[n + 1]))
        gtn.learn_from_plan(plan)
    assert set(gtn.edge_list()) == expected_edges
    assert len(gtn.edge_list()) == len(expected_edges)  # no duplicates
    assert set(gtn.selectors) == set(expected_samples)
    for node, samples in expected_samples.items():
        sel = gtn.selectors[node]
        assert sel.y == [a for _, a in samples]
        torch.testing.assert_close(sel.X, torch.stack([h for h, _ in samples]), rtol=0, atol=0)
        assert set(sel.classes) == set(gtn.successors(node))
    assert STOP not in gtn.edges and all(START not in v for v in gtn.edges.values())


def test_learned_network_reproduces_the_expert_on_training_and_new_problems():
    app = ToyApp()
    gtn = make_gtn(app)
    for seed in range(30):
        gtn.learn_from_plan(expert_plan(app, seed)[0])

    def accuracy(seeds) -> float:
        agree = total = 0
        for seed in seeds:
            plan, inst = expert_plan(app, seed)
            nodes, states = plan[0::2], plan[1::2]
            for n in range(len(states)):
                probs, _ = gtn.edge_probabilities(nodes[n], states[n], inst.goal)
                agree += max(probs, key=probs.get) == nodes[n + 1]
                total += 1
        return agree / total

    assert accuracy(range(30)) >= 0.95  # L2-regularised (C = 1): not an interpolator
    assert accuracy(range(100, 160)) >= 0.9


def test_online_growth_one_sample_at_a_time():
    app = ToyApp()
    gtn = make_gtn(app)
    inst = app.sample_instance(0)
    h = gtn.edge_feature(START, inst.initial, inst.goal)
    assert gtn.edge_probabilities(START, inst.initial, inst.goal) == ({}, None)
    assert gtn.add_sample(START, h, "pick") is True
    assert gtn.add_sample(START, h, "pick") is False  # edge already there
    assert gtn.edge_probabilities(START, inst.initial, inst.goal)[0] == {"pick": 1.0}
    with pytest.raises(GtnInputError, match="stop"):
        gtn.add_edge(STOP, "pick")
    with pytest.raises(GtnInputError, match="start"):
        gtn.add_edge("pick", START)


def test_bad_plans_raise():
    app = ToyApp()
    gtn = make_gtn(app)
    plan, _ = expert_plan(app, 0)
    with pytest.raises(GtnInputError, match="odd length"):
        gtn.learn_from_plan(plan[:-1])
    with pytest.raises(GtnInputError, match="must begin"):
        gtn.learn_from_plan(["pick", *plan[1:]])
    with pytest.raises(GtnInputError, match=r"plan\[1\]: expected a State"):
        gtn.learn_from_plan([START, "x", "pick", plan[1], STOP])


def test_dot_and_drawing(tmp_path):
    app = ToyApp()
    gtn = make_gtn(app)
    for seed in range(6):
        gtn.learn_from_plan(expert_plan(app, seed)[0])
    dot = gtn.to_dot()
    assert dot.startswith("digraph GTN {")
    for u, v in gtn.edge_list():
        count = gtn.selectors[u].y.count(v)
        assert f'"{u}" -> "{v}" [label="{count}"];' in dot
    assert dot.count("->") == len(gtn.edge_list())
    path = tmp_path / "gtn.png"
    gtn.draw(path)
    assert path.stat().st_size > 1000
    fig, ax = plt.subplots()
    assert gtn.draw(ax) is fig
    plt.close(fig)
    g = gtn.to_networkx()
    assert set(g.edges) == set(gtn.edge_list())


def test_save_load_round_trip(tmp_path):
    app = ToyApp()
    gtn = make_gtn(app)
    for seed in range(10):
        gtn.learn_from_plan(expert_plan(app, seed)[0])
    gtn.save(tmp_path / "gtn.json")
    again = GeometricTaskNetwork.load(tmp_path / "gtn.json")
    assert again.edge_list() == gtn.edge_list() and again.nodes == gtn.nodes
    inst = app.sample_instance(77)
    for node in gtn.edges:
        assert (
            again.edge_probabilities(node, inst.initial, inst.goal)[0]
            == gtn.edge_probabilities(node, inst.initial, inst.goal)[0]
        )
    assert json.loads((tmp_path / "gtn.json").read_text())["format_version"] == 1
    (tmp_path / "bad.json").write_text('{"format": "other"}')
    with pytest.raises(ModelFormatError, match="expected format"):
        GeometricTaskNetwork.load(tmp_path / "bad.json")
    with pytest.raises(ModelFormatError, match="cannot read"):
        GeometricTaskNetwork.load(tmp_path / "missing.json")


def expert_plan_with_branches(app: ToyApp, seed: int) -> list:
    """As :func:`expert_plan`, with every action a ``(skill, branch)`` pair."""
    inst = app.sample_instance(seed)
    plan, s = [START, inst.initial], inst.initial
    while (d := app.expert_decision(s, inst.goal)) is not None:
        s = app.execute(*d, s).final_state
        plan += [d, s]
    return [*plan, STOP]


def test_node_branches_end_the_feature_with_the_branch_that_ran(tmp_path):
    """A node of ``node_branches`` learns ``h`` followed by the one-hot of the branch its skill ran, the
    other nodes ``h`` alone; the block is named and sized, saved, and a wrong or missing branch refused."""
    app = ToyApp()
    feat = EdgeFeature.for_skills(app.skills, start_objects=app.objects, facts=app.fact_schema)
    gtn = GeometricTaskNetwork(feat, "BayesianLogisticSelector", node_branches={"pick": ["left", "right"]})
    plans = [expert_plan_with_branches(app, seed) for seed in range(10)]
    expected: dict[str, list[torch.Tensor]] = {}
    for plan in plans:
        gtn.learn_from_plan(plan)
        actions, states = plan[0::2], plan[1::2]
        for n in range(len(states)):
            node = actions[n] if isinstance(actions[n], str) else actions[n][0]
            h = feat(states[n], node, states[-1])
            if node == "pick":
                h = torch.cat([h, torch.tensor([actions[n][1] == "left", actions[n][1] == "right"]).double()])
            expected.setdefault(node, []).append(h)
    for node, rows in expected.items():
        assert torch.equal(gtn.selectors[node].X, torch.stack(rows)), node
    assert {a[1] for p in plans for a in p[2:-1:2] if a[0] == "pick"} == {"left", "right"}
    assert gtn.feature_dim("pick") == feat.dim("pick") + 2 and gtn.feature_dim("drop") == feat.dim("drop")
    assert gtn.feature_blocks("pick") == [*feat.blocks("pick"), ("branch/pick", 2)]
    assert gtn.selectors["pick"].block_layout(gtn.feature_dim("pick"))[-1] == ("branch/pick", 2)

    inst = app.sample_instance(50)
    unknown = gtn.edge_feature("pick", inst.initial, inst.goal)
    assert unknown[-2:].tolist() == [0.0, 0.0] and torch.equal(unknown[:-2], feat(inst.initial, "pick", inst.goal))
    with pytest.raises(GtnInputError, match="'up' is not a branch of node 'pick'"):
        gtn.edge_feature("pick", inst.initial, inst.goal, "up")
    with pytest.raises(GtnInputError, match=r"plan\[2\]: node 'pick' has node_branches"):
        gtn.learn_from_plan([START, inst.initial, "pick", inst.goal, STOP])

    gtn.save(tmp_path / "gtn.json")
    again = GeometricTaskNetwork.load(tmp_path / "gtn.json")
    assert again.node_branches == {"pick": ("left", "right")}
    for branch in ("left", "right"):
        assert (
            again.edge_probabilities("pick", inst.initial, inst.goal, branch)[0]
            == gtn.edge_probabilities("pick", inst.initial, inst.goal, branch)[0]
        )
    older = json.loads((tmp_path / "gtn.json").read_text())
    del older["node_branches"]  # a file written before node_branches existed
    assert GeometricTaskNetwork.from_state_dict(older).node_branches == {}
    for bad in ({"start": ["a"]}, {"pick": []}, {"pick": ["left", "left"]}, {"pick": "left"}):
        with pytest.raises(GtnInputError, match="node_branches"):
            GeometricTaskNetwork(feat, node_branches=bad)
