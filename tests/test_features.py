"""Feature extractors against homogeneous-matrix / scipy references."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from gtn_torch.errors import GtnInputError
from gtn_torch.features import (
    EdgeFeature,
    FactEncoder,
    FullState,
    RelativeFrameChain,
    extractor_from_config,
    relative_pose,
)
from gtn_torch.features.extractors import fold_order
from gtn_torch.features.factories import full_state
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.state import State

SKILLS = {
    "pick": SkillSpec("pick", ("cap",), ("a", "b")),
    "attach": SkillSpec("attach", ("cap", "peg")),
}
FACTS = {"standing": "bool", "face": ["top", "side", "bottom"], "weight": "number"}


def rand_pose(rng: np.random.Generator) -> list[float]:
    q = Rotation.random(random_state=rng).as_quat()  # xyzw
    return list(rng.uniform(-1, 1, 3)) + [q[3], q[0], q[1], q[2]]


def rand_state(rng, facts=None) -> State:
    return State(
        ee_pose=rand_pose(rng),
        gripper=float(rng.uniform()),
        objects={"cap": rand_pose(rng), "peg": rand_pose(rng), "pallet": rand_pose(rng)},
        facts=facts if facts is not None else {"standing": True, "face": "side", "weight": 0.25},
    )


def matrix(pose) -> np.ndarray:
    p = np.asarray(pose, dtype=float)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([p[4], p[5], p[6], p[3]]).as_matrix()
    T[:3, 3] = p[:3]
    return T


def ref_relative(pi, pj, rotation="quat") -> np.ndarray:
    """Brute force: T_i^{-1} T_j with scipy, quaternion sign w >= 0."""
    T = np.linalg.inv(matrix(pi)) @ matrix(pj)
    r = Rotation.from_matrix(T[:3, :3])
    if rotation == "logmap":
        return np.concatenate([T[:3, 3], r.as_rotvec()])
    x, y, z, w = r.as_quat()
    q = np.array([w, x, y, z])
    return np.concatenate([T[:3, 3], q if w >= 0 else -q])


@pytest.mark.parametrize("rotation", ["quat", "logmap"])
def test_relative_pose_matches_homogeneous_matrices(rotation):
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = rand_pose(rng), rand_pose(rng)
        got = relative_pose(
            torch.tensor(a, dtype=torch.float64), torch.tensor(b, dtype=torch.float64), rotation
        )
        np.testing.assert_allclose(got.numpy(), ref_relative(a, b, rotation), atol=1e-10)
        if rotation == "quat":
            assert got[3] >= 0
        else:
            assert float(got[3:].norm()) <= np.pi + 1e-12


def test_relative_pose_is_batched():
    rng = np.random.default_rng(1)
    A = torch.tensor([rand_pose(rng) for _ in range(6)], dtype=torch.float64).reshape(2, 3, 7)
    B = torch.tensor([rand_pose(rng) for _ in range(6)], dtype=torch.float64).reshape(2, 3, 7)
    out = relative_pose(A, B)
    assert out.shape == (2, 3, 7)
    np.testing.assert_allclose(
        out[1, 2].numpy(), ref_relative(A[1, 2].tolist(), B[1, 2].tolist()), atol=1e-10
    )


def test_quaternion_sign_does_not_change_the_feature():
    rng = np.random.default_rng(2)
    s = rand_state(rng)
    d = s.to_dict()
    d["objects"]["cap"][3:] = [-v for v in d["objects"]["cap"][3:]]
    d["ee_pose"][3:] = [-v for v in d["ee_pose"][3:]]
    chain = RelativeFrameChain(SKILLS, facts=FACTS)
    torch.testing.assert_close(chain(s, "attach"), chain(State.from_dict(d), "attach"), rtol=0, atol=1e-12)


@pytest.mark.parametrize("rotation", ["quat", "logmap"])
def test_chain_feature_layout_and_values(rotation):
    rng = np.random.default_rng(3)
    s = rand_state(rng)
    chain = RelativeFrameChain(SKILLS, facts=FACTS, rotation=rotation)
    v = chain(s, SKILLS["attach"])
    r = 7 if rotation == "quat" else 6
    assert v.shape == (chain.dim("attach"),) == (2 * r + 1 + 3 + 1,)
    ee, cap, peg = s.ee_pose.tolist(), s.objects["cap"].tolist(), s.objects["peg"].tolist()
    np.testing.assert_allclose(v[:r].numpy(), ref_relative(ee, cap, rotation), atol=1e-10)
    np.testing.assert_allclose(v[r : 2 * r].numpy(), ref_relative(cap, peg, rotation), atol=1e-10)
    assert v[2 * r :].tolist() == [1.0, 0.0, 1.0, 0.0, 0.25]  # standing, one-hot face=side, weight
    assert v.dtype == torch.float64
    # the node name and the spec give the same feature
    torch.testing.assert_close(chain(s, "attach"), v)


def test_chain_is_invariant_to_a_rigid_motion_of_the_whole_scene():
    rng = np.random.default_rng(4)
    s = rand_state(rng)
    G = matrix(rand_pose(rng))

    def move(pose):
        T = G @ matrix(pose)
        x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
        return list(T[:3, 3]) + [w, x, y, z]

    moved = State(
        move(s.ee_pose.tolist()), s.gripper, {k: move(v.tolist()) for k, v in s.objects.items()}, s.facts
    )
    for rotation in ("quat", "logmap"):
        chain = RelativeFrameChain(SKILLS, facts=FACTS, rotation=rotation)
        torch.testing.assert_close(chain(s, "attach"), chain(moved, "attach"), rtol=0, atol=1e-10)
    # the body-frame edge feature is invariant too; the world-frame one is not (translations rotate)
    goal = rand_state(rng)
    moved_goal = State(
        move(goal.ee_pose.tolist()),
        goal.gripper,
        {k: move(v.tolist()) for k, v in goal.objects.items()},
        goal.facts,
    )
    body = EdgeFeature.for_skills(SKILLS, facts=FACTS, translation="body")
    torch.testing.assert_close(body(s, "attach", goal), body(moved, "attach", moved_goal), rtol=0, atol=1e-10)
    world = EdgeFeature.for_skills(SKILLS, facts=FACTS)
    assert not torch.allclose(world(s, "attach", goal), world(moved, "attach", moved_goal), atol=1e-6)


def test_edge_feature_layout_and_values():
    rng = np.random.default_rng(5)
    s, g = rand_state(rng), rand_state(rng, facts={"standing": False, "face": "top"})
    edge = EdgeFeature.for_skills(SKILLS, facts=FACTS)
    h = edge(s, "pick", g)
    assert h.shape == (edge.dim("pick"),) == (2 * 7 + 1 + 5 + (7 + 5),)
    for k, name in enumerate(["ee", "cap"]):
        cur = s.ee_pose if name == "ee" else s.objects[name]
        tgt = g.ee_pose if name == "ee" else g.objects[name]
        block = h[7 * k : 7 * k + 7]
        np.testing.assert_allclose(block[:3].numpy(), (tgt[:3] - cur[:3]).numpy(), atol=1e-12)
        # rotation q_t^* q_G: the orientation of the goal in the current frame
        np.testing.assert_allclose(
            block[3:].numpy(), ref_relative(cur.tolist(), tgt.tolist())[3:], atol=1e-10
        )
    assert h[14].item() == pytest.approx(s.gripper)
    assert h[15:20].tolist() == [1.0, 0.0, 1.0, 0.0, 0.25]
    chain = RelativeFrameChain(SKILLS, facts=FACTS)
    torch.testing.assert_close(h[20:], chain(g, "pick"))
    assert h[20 + 7 :].tolist() == [0.0, 1.0, 0.0, 0.0, 0.0]  # goal facts (weight missing -> 0)
    # the start node's objects: all objects by default
    assert edge.objects_by_node["start"] == ("cap", "peg")
    assert edge(s, "start", g).shape == (edge.dim("start"),)


def test_full_state_layout():
    rng = np.random.default_rng(6)
    s, g = rand_state(rng), rand_state(rng)
    full = FullState(("cap", "peg", "pallet"), facts={"standing": "bool"})
    v = full(s)
    assert v.shape == (full.dim(),) == (7 + 1 + 3 * 7 + 1,)
    q = s.ee_pose[3:] * (1 if s.ee_pose[3] >= 0 else -1)
    torch.testing.assert_close(v[:7], torch.cat([s.ee_pose[:3], q]))
    torch.testing.assert_close(v[8 + 7 : 8 + 10], s.objects["peg"][:3])
    both = FullState(("cap", "peg", "pallet"), facts={"standing": "bool"}, with_goal=True)
    torch.testing.assert_close(both(s, None, g), torch.cat([full(s), full(g)]))
    assert both.dim() == 2 * full.dim()


def test_fact_encoder():
    enc = FactEncoder(FACTS)
    assert enc.dim == 5
    assert enc({}).tolist() == [0.0] * 5
    assert enc({"face": "bottom", "standing": 0, "weight": 2}).tolist() == [0.0, 0.0, 0.0, 1.0, 2.0]
    with pytest.raises(GtnInputError, match="face"):
        enc({"face": "diagonal"})
    with pytest.raises(GtnInputError, match="weight"):
        enc({"weight": "heavy"})
    with pytest.raises(GtnInputError, match="fact schema"):
        FactEncoder({"x": "colour"})


def test_fact_encoder_joint_one_hot_against_itertools_product():
    """The joint block is one-hot at the combination's place in ``itertools.product`` of the bool and
    categorical facts (numbers left out; a missing category is its own value)."""
    import itertools

    enc = FactEncoder(FACTS, joint=True)
    assert enc.dim == 5 + 2 * 4 and enc.blocks()[-1] == ("fact/joint", 8)
    seen = []
    for k, (standing, face) in enumerate(itertools.product([False, True], [None, "top", "side", "bottom"])):
        facts = {"standing": standing, "weight": 0.5, **({} if face is None else {"face": face})}
        x = enc(facts)
        assert x[:5].tolist() == FactEncoder(FACTS)(facts).tolist()
        assert x[5:].tolist() == [float(j == k) for j in range(8)], (standing, face)
        seen.append(int(x[5:].argmax()))
    assert seen == list(range(8))
    many = {f"f{i}": ["a", "b", "c"] for i in range(6)}  # 4 ** 6 combinations
    with pytest.raises(GtnInputError, match="fact_joint.*4096 combinations"):
        FactEncoder(many, joint=True)
    assert FactEncoder(many).dim == 18


def test_the_joint_fact_block_lets_a_linear_selector_learn_a_conjunction():
    """XOR of two facts, which no linear row over the separate facts represents, is learned over the joint
    one-hot; and a combination no sample showed is less sure than a linear extrapolation over the facts."""
    from gtn_torch.selectors.bayesian import BayesianLogisticSelector

    schema = {"a": "bool", "b": "bool"}
    combos = [(0, 0), (0, 1), (1, 0), (1, 1)]

    def fit(joint, cells, label):
        enc = FactEncoder(schema, joint=joint)
        sel = BayesianLogisticSelector(["x", "y"], open_set=False)
        for a, b in cells:
            for _ in range(3):
                sel.add_sample(enc({"a": a, "b": b}), label(a, b))
        return enc, sel

    def xor(a, b):
        return "x" if a != b else "y"

    for joint in (True, False):
        enc, sel = fit(joint, combos, xor)
        right = [sel.predict(enc({"a": a, "b": b})) for a, b in combos]
        ok = all(label == xor(a, b) and p > 0.8 for (label, p), (a, b) in zip(right, combos))
        assert ok == joint, (joint, right)
    unseen = {}
    for joint in (True, False):
        enc, sel = fit(joint, combos[:3], lambda a, b: "x" if a else "y")
        unseen[joint] = sel.predict(enc({"a": 1, "b": 1}))[1]
    assert unseen[True] < 0.8 < unseen[False]


def test_config_round_trip():
    rng = np.random.default_rng(7)
    s, g = rand_state(rng), rand_state(rng)
    for ex in (
        RelativeFrameChain(SKILLS, facts=FACTS, rotation="logmap", include_gripper=True),
        EdgeFeature.for_skills(SKILLS, facts=FACTS, translation="body"),
        FullState(("cap",), facts=FACTS, with_goal=True),
        RelativeFrameChain(SKILLS, facts=FACTS, fact_joint=True),
        EdgeFeature.for_skills(SKILLS, facts=FACTS, fact_joint=True),
        FullState(("cap",), facts=FACTS, with_goal=True, fact_joint=True),
    ):
        again = extractor_from_config(ex.config())
        torch.testing.assert_close(again(s, "attach", g), ex(s, "attach", g), rtol=0, atol=0)


def test_bad_inputs_raise_with_names():
    chain = RelativeFrameChain(SKILLS)
    rng = np.random.default_rng(8)
    s = rand_state(rng, facts={})
    with pytest.raises(GtnInputError, match="unknown node 'place'"):
        chain(s, "place")
    with pytest.raises(GtnInputError, match="state"):
        chain(torch.zeros(7), "pick")
    with pytest.raises(GtnInputError, match="goal"):
        EdgeFeature.for_skills(SKILLS)(s, "pick", None)
    with pytest.raises(GtnInputError, match="no object 'cup'"):
        RelativeFrameChain({"x": SkillSpec("x", ("cup",))})(s, "x")
    with pytest.raises(GtnInputError, match="rotation"):
        RelativeFrameChain(SKILLS, rotation="euler")


def _with_cap(state: State, pose) -> State:
    import dataclasses

    objects = dict(state.objects)
    objects["cap"] = torch.as_tensor(pose, dtype=torch.float64)
    return dataclasses.replace(state, objects=objects)


def test_canonical_pose_is_the_equivalent_orientation_nearest_the_world_axes():
    """Brute force with scipy over all q * g (g in the group): for a cube the one with the smallest rotation
    angle; for the square about z the one whose local x axis is nearest world x."""
    from scipy.spatial.transform import Rotation

    from gtn_torch.geometry.symmetry import canonical_symmetric_pose, symmetry_rotations

    rng = np.random.default_rng(3)
    poses = torch.tensor([rand_pose(rng) for _ in range(200)], dtype=torch.float64)
    for group in ("cube", "square_z"):
        G = Rotation.from_matrix(symmetry_rotations(group).numpy())
        got = canonical_symmetric_pose(poses, group)
        for pose, c in zip(poses.numpy(), got.numpy()):
            candidates = Rotation.from_quat(pose[3:], scalar_first=True) * G
            score = -candidates.magnitude() if group == "cube" else candidates.apply([1.0, 0.0, 0.0])[:, 0]
            best = candidates[int(np.argmax(score))]
            assert (best.inv() * Rotation.from_quat(c[3:], scalar_first=True)).magnitude() < 1e-9
            np.testing.assert_allclose(c[:3], pose[:3])


def test_canonical_pose_nearest_a_reference_frame():
    """With a reference orientation, brute force with scipy over all q * g: for a cube the one nearest the
    reference (smallest angle of q_ref^-1 q g), for the square about z the one whose local x is nearest the
    reference's x axis; an upright square cap's turn relative to a yawed reference is then within 45 deg."""
    from scipy.spatial.transform import Rotation

    from gtn_torch.geometry.symmetry import canonical_symmetric_pose, symmetry_rotations

    rng = np.random.default_rng(5)
    poses = torch.tensor([rand_pose(rng) for _ in range(200)], dtype=torch.float64)
    refs = torch.tensor([rand_pose(rng)[3:] for _ in range(200)], dtype=torch.float64)
    for group in ("cube", "square_z"):
        G = Rotation.from_matrix(symmetry_rotations(group).numpy())
        got = canonical_symmetric_pose(poses, group, refs)
        for pose, ref, c in zip(poses.numpy(), refs.numpy(), got.numpy()):
            r_ref = Rotation.from_quat(ref, scalar_first=True)
            candidates = Rotation.from_quat(pose[3:], scalar_first=True) * G
            if group == "cube":
                score = -(r_ref.inv() * candidates).magnitude()
            else:
                score = candidates.apply([1.0, 0.0, 0.0]) @ r_ref.apply([1.0, 0.0, 0.0])
            best = candidates[int(np.argmax(score))]
            assert (best.inv() * Rotation.from_quat(c[3:], scalar_first=True)).magnitude() < 1e-9
            np.testing.assert_allclose(c[:3], pose[:3])
    yaws = np.radians(np.linspace(-180, 180, 73))
    upright = torch.tensor([[0, 0, 0, *Rotation.from_euler("z", y).as_quat(scalar_first=True)] for y in yaws])
    peg = torch.tensor(Rotation.from_euler("z", 40, degrees=True).as_quat(scalar_first=True)).expand(len(yaws), 4)
    rel = Rotation.from_quat(canonical_symmetric_pose(upright, "square_z", peg)[:, 3:].numpy(), scalar_first=True)
    turn = (Rotation.from_quat(peg.numpy(), scalar_first=True).inv() * rel).as_euler("zyx", degrees=True)[:, 0]
    assert np.all(np.abs(turn) <= 45 + 1e-9)


def test_symmetric_object_features_ignore_the_symmetry():
    """A cube turned by one of its symmetries (another face up) is the same cube: with
    ``canonical_symmetric`` the chain and edge features do not change; without it they do."""
    skills = {"pick": SkillSpec("pick", ("cap",), ("a", "b"), object_symmetries=(("cap", "cube"),))}
    rng = np.random.default_rng(4)
    state, goal = rand_state(rng), rand_state(rng)
    turn = Rotation.from_euler("x", 90, degrees=True) * Rotation.from_euler("z", 180, degrees=True)
    cap = state.object_pose("cap").numpy()
    r = Rotation.from_quat([*cap[4:], cap[3]]) * turn  # a rotation in the cube's own frame
    q = r.as_quat()
    turned = _with_cap(state, [*cap[:3], q[3], q[0], q[1], q[2]])
    chain = RelativeFrameChain(skills, canonical_symmetric=True)
    edge = EdgeFeature.for_skills(skills, canonical_symmetric=True)
    assert chain.object_symmetries == {"cap": "cube"} and edge.object_symmetries == {"cap": "cube"}
    torch.testing.assert_close(chain(turned, skills["pick"]), chain(state, skills["pick"]))
    torch.testing.assert_close(edge(turned, "pick", goal), edge(state, "pick", goal))
    plain = RelativeFrameChain(skills)
    assert not torch.allclose(plain(turned, skills["pick"]), plain(state, skills["pick"]))
    for ex in (chain, edge):  # the symmetries survive a checkpoint
        again = extractor_from_config(ex.config())
        torch.testing.assert_close(again(turned, "pick", goal), ex(turned, "pick", goal))
    with pytest.raises(GtnInputError, match="object_symmetries"):
        RelativeFrameChain(skills, object_symmetries={"cap": "sphere"})


def test_chain_in_next_fold_against_homogeneous_matrices():
    """chain_translation="in_next" and fold vs brute force T_j^{-1} T_i (scipy) and numpy abs."""
    rng = np.random.default_rng(11)
    s = rand_state(rng)
    chain = RelativeFrameChain(SKILLS, facts=FACTS, chain_translation="in_next", fold=True)
    v = chain(s, "attach")
    assert v.shape == (chain.dim("attach"),) == (2 * 7 + 2 * 6 + 5,)
    frames = [s.ee_pose.tolist(), s.objects["cap"].tolist(), s.objects["peg"].tolist()]
    for k in range(2):
        pi, pj = frames[k], frames[k + 1]
        t_in_next = (np.linalg.inv(matrix(pj)) @ matrix(pi))[:3, 3]  # frame i's origin in frame j
        rot = ref_relative(pi, pj)[3:]  # rotation unchanged: q_i^* q_j, w >= 0
        np.testing.assert_allclose(v[7 * k : 7 * k + 3].numpy(), t_in_next, atol=1e-12)
        np.testing.assert_allclose(v[7 * k + 3 : 7 * k + 7].numpy(), rot, atol=1e-10)
        fold = v[14 + 6 * k : 20 + 6 * k].numpy()
        np.testing.assert_allclose(fold, np.abs(np.concatenate([t_in_next, rot[1:]])), atol=1e-10)
    assert v[26:].tolist() == [1.0, 0.0, 1.0, 0.0, 0.25]
    # the default is the paper's chain
    paper = RelativeFrameChain(SKILLS, facts=FACTS)(s, "attach")
    np.testing.assert_allclose(paper[:7].numpy(), ref_relative(frames[0], frames[1]), atol=1e-10)


def test_fold_order_sorts_the_folded_plane_of_square_frames_and_makes_a_corner_a_half_space():
    """``fold_order=[frames]`` appends min / max of |x|, |y| of every folded translation expressed in one of
    those frames (chain, current pairs, current positions), checked against numpy's sort of the fold; other
    transforms get none. With it, "in a corner of a square bin" (both |x| and |y| above a bound: a
    conjunction no row of the fold separates) is one half-space of the feature."""
    rng = np.random.default_rng(15)
    s, g = rand_state(rng), rand_state(rng)
    plain = RelativeFrameChain(SKILLS, facts=FACTS, chain_translation="in_next", fold=True)
    chain = RelativeFrameChain(SKILLS, facts=FACTS, chain_translation="in_next", fold=True, fold_order=["peg"])
    v0, v = plain(s, "attach"), chain(s, "attach")
    assert v.shape == (chain.dim("attach"),) == (2 * 7 + 2 * 6 + 2 + 5,)
    torch.testing.assert_close(v[:26], v0[:26])
    cap_in_peg = v0[20:22].numpy()  # the fold of cap -> peg (in_next: the cap in the peg's frame)
    np.testing.assert_allclose(v[26:28].numpy(), np.sort(cap_in_peg))
    assert [n for n, _ in chain.blocks("attach")][6] == "cap->peg/order"
    prev = RelativeFrameChain(SKILLS, facts=FACTS, fold=True, fold_order=["cap"])(s, "attach")
    np.testing.assert_allclose(prev[26:28].numpy(), np.sort(np.abs(prev[7:9].numpy())))  # in_prev: peg in cap
    for kwargs, node in (({"skill_views": "all"}, "attach"), ({"current_positions": True}, "start")):
        base = EdgeFeature.for_skills(SKILLS, facts=FACTS, fold=True, chain_translation="in_next", **kwargs)
        edge = EdgeFeature.for_skills(
            SKILLS, facts=FACTS, fold=True, chain_translation="in_next", fold_order=["peg"], **kwargs
        )
        h0, h = base(s, node, g), edge(s, node, g)
        assert h.shape == (edge.dim(node),)
        at, at0 = _offsets(edge.blocks(node)), _offsets(base.blocks(node))
        for name, size in base.blocks(node):  # every number of the plain feature is still there
            torch.testing.assert_close(h[at[name] : at[name] + size], h0[at0[name] : at0[name] + size])
        orders = [n for n, k in edge.blocks(node) if "order" in n]
        assert orders and all(n.endswith("->peg/order") or n.endswith("_in_peg") for n in orders), orders
        for name in orders:
            src = name.replace("pos_order/", "pos_abs/") if name.startswith("pos_order/") else name[:-5] + "fold"
            np.testing.assert_allclose(
                h[at[name] : at[name] + 2].numpy(), np.sort(h0[at0[src] : at0[src] + 2].numpy()), atol=1e-12
            )
        torch.testing.assert_close(extractor_from_config(edge.config())(s, node, g), h)
    # a corner of a square bin of half-width 0.2 m: |x| > 0.15 and |y| > 0.15
    xy = rng.uniform(-0.2, 0.2, size=(4000, 2))
    corner = np.all(np.abs(xy) > 0.15, axis=1)
    assert np.array_equal(fold_order(torch.tensor(np.c_[xy, np.zeros(len(xy))]))[:, 0].numpy() > 0.15, corner)
    fold = np.abs(xy)
    best = max(  # the best single row w . |xy| > c of the fold alone misclassifies some
        np.mean((fold @ np.array([np.cos(a), np.sin(a)]) > c) == corner)
        for a in np.linspace(0, np.pi / 2, 46)
        for c in np.linspace(0, 0.3, 61)
    )
    assert best < 0.99
    for bad in (True, "peg", [1]):
        with pytest.raises(GtnInputError, match="fold_order"):
            RelativeFrameChain(SKILLS, facts=FACTS, fold=True, fold_order=bad)
    with pytest.raises(GtnInputError, match="fold_order"):
        EdgeFeature.for_skills(SKILLS, facts=FACTS, fold_order=["peg"])
    with pytest.raises(GtnInputError, match=r"fold_order: \['bin'\] are not frames"):
        EdgeFeature.for_skills(SKILLS, facts=FACTS, fold=True, fold_order=["peg", "bin"])


def _offsets(blocks) -> dict[str, int]:
    """Block name -> its first index in the feature."""
    out, i = {}, 0
    for name, size in blocks:
        out[name] = i
        i += size
    return out


def test_context_objects_extend_the_branch_chain_only():
    """A skill's context objects are frames of its branch feature (after its objects), against scipy;
    the edge feature of the same node and the skill's model frames do not see them."""
    rng = np.random.default_rng(12)
    s, g = rand_state(rng), rand_state(rng)
    pick = SkillSpec("pick", ("cap",), ("a", "b"), context_objects=("pallet",))
    skills = {**SKILLS, "pick": pick}
    chain = RelativeFrameChain(skills, facts=FACTS, chain_translation="in_next")
    v = chain(s, pick)
    assert v.shape == (chain.dim(pick),) == (2 * 7 + 5,) and pick.n_frames == 2
    assert torch.equal(v, chain(s, "pick"))
    cap_in_pallet = (np.linalg.inv(matrix(s.objects["pallet"].tolist())) @ matrix(s.objects["cap"].tolist()))[:3, 3]
    np.testing.assert_allclose(v[7:10].numpy(), cap_in_pallet, atol=1e-12)
    assert [n for n, _ in chain.blocks(pick)][2:4] == ["cap->pallet/translation", "cap->pallet/rotation"]
    plain = EdgeFeature.for_skills(SKILLS, facts=FACTS, fold=True)
    edge = EdgeFeature.for_skills(skills, facts=FACTS, fold=True)
    assert torch.equal(edge(s, "pick", g), plain(s, "pick", g))
    assert edge.dim("pick") == sum(n for _, n in edge.blocks("pick")) == edge(s, pick, g).numel()
    with pytest.raises(GtnInputError, match="context_objects"):
        SkillSpec("pick", ("cap",), context_objects=("cap",))
    assert SkillSpec.from_json(pick.to_json()) == pick


def test_edge_feature_current_positions_and_fold():
    rng = np.random.default_rng(12)
    s, g = rand_state(rng), rand_state(rng)
    base = EdgeFeature.for_skills(SKILLS, facts=FACTS)
    edge = EdgeFeature.for_skills(SKILLS, facts=FACTS, fold=True, current_positions=True)
    h, h0 = edge(s, "attach", g), base(s, "attach", g)
    assert h.shape == (edge.dim("attach"),)
    n = 3  # ee, cap, peg
    torch.testing.assert_close(h[: 7 * n], h0[: 7 * n])  # h_tG unchanged
    blocks = h0[: 7 * n].reshape(n, 7).numpy()
    np.testing.assert_allclose(
        h[7 * n : 13 * n].reshape(n, 6).numpy(), np.abs(np.concatenate([blocks[:, :3], blocks[:, 4:]], 1))
    )
    frames = [s.ee_pose.tolist(), s.objects["cap"].tolist(), s.objects["peg"].tolist()]
    ref = [(np.linalg.inv(matrix(frames[j])) @ matrix(frames[i]))[:3, 3] for j in range(n) for i in range(n) if i != j]
    ref = np.concatenate(ref)
    np.testing.assert_allclose(h[-2 * ref.size :].numpy(), np.concatenate([ref, np.abs(ref)]), atol=1e-12)
    again = extractor_from_config(edge.config())
    torch.testing.assert_close(again(s, "attach", g), h)
    with pytest.raises(GtnInputError, match="chain_translation"):
        RelativeFrameChain(SKILLS, chain_translation="sideways")


def test_edge_feature_skill_views_see_the_current_state_through_each_skill():
    """``skill_views``: the start node's ``h`` ends with the current transforms of every skill's branch
    chain, each pair once, checked against scipy's matrices (frame i in frame j, ``in_next``)."""
    rng = np.random.default_rng(13)
    s, g = rand_state(rng), rand_state(rng)
    skills = {**SKILLS, "pick": SkillSpec("pick", ("cap",), ("a", "b"), context_objects=("peg",))}
    base = EdgeFeature.for_skills(skills, facts=FACTS, chain_translation="in_next")
    views = EdgeFeature.for_skills(skills, facts=FACTS, chain_translation="in_next", skill_views="start")
    assert views.current_pairs == {"start": (("ee", "cap"), ("cap", "peg"))}  # pick's and attach's, once
    h, h0 = views(s, "start", g), base(s, "start", g)
    assert h.shape == (views.dim("start"),) == (base.dim("start") + 2 * 7,)
    torch.testing.assert_close(h[: h0.numel()], h0)
    poses = {"ee": s.ee_pose.tolist(), "cap": s.objects["cap"].tolist(), "peg": s.objects["peg"].tolist()}
    for k, (a, b) in enumerate((("ee", "cap"), ("cap", "peg"))):
        rel = np.linalg.inv(matrix(poses[b])) @ matrix(poses[a])  # frame a in frame b
        got = h[h0.numel() + 7 * k : h0.numel() + 7 * (k + 1)].numpy()
        np.testing.assert_allclose(got[:3], rel[:3, 3], atol=1e-12)
        ref_q = (Rotation.from_matrix(matrix(poses[a])[:3, :3]).inv() * Rotation.from_matrix(matrix(poses[b])[:3, :3]))
        xyzw = ref_q.as_quat()
        wxyz = np.array([xyzw[3], *xyzw[:3]]) * (1 if xyzw[3] >= 0 else -1)
        np.testing.assert_allclose(got[3:], wxyz, atol=1e-12)
    # other nodes are unchanged; "all" gives every node the same pairs
    torch.testing.assert_close(views(s, "attach", g), base(s, "attach", g))
    every = EdgeFeature.for_skills(skills, facts=FACTS, skill_views="all", fold=True)
    assert set(every.current_pairs) == {"pick", "attach", "start"}
    assert every(s, "attach", g).shape == (every.dim("attach"),)
    torch.testing.assert_close(extractor_from_config(views.config())(s, "start", g), h)
    with pytest.raises(GtnInputError, match="skill_views"):
        EdgeFeature.for_skills(skills, skill_views="first")
    with pytest.raises(GtnInputError, match=r"current_pairs\['start'\]"):
        EdgeFeature({"start": ("cap",)}, current_pairs={"start": [("cap", "tray")]})


def test_a_context_only_object_is_a_start_object_and_a_full_state_object():
    """An object only a branch feature names (``context_objects``, moved by no skill) is among the start
    node's objects and the world state's, so ``skill_views`` can name it; its transform matches scipy's."""
    rng = np.random.default_rng(14)
    s, g = rand_state(rng), rand_state(rng)
    skills = {"pick": SkillSpec("pick", ("cap",), ("a", "b"), context_objects=("pallet",))}
    edge = EdgeFeature.for_skills(skills, facts=FACTS, chain_translation="in_next", skill_views="start")
    assert edge.objects_by_node["start"] == ("cap", "pallet")
    assert edge.current_pairs["start"] == (("ee", "cap"), ("cap", "pallet"))
    h = edge(s, "start", g)
    rel = np.linalg.inv(matrix(s.objects["pallet"].tolist())) @ matrix(s.objects["cap"].tolist())
    np.testing.assert_allclose(h[-7:-4].numpy(), rel[:3, 3], atol=1e-12)
    assert full_state(skills).objects == ("cap", "pallet")


def _moved(state: State, obj: str, rng) -> State:
    d = state.to_dict()
    if obj == "ee":
        d["ee_pose"] = rand_pose(rng)
    else:
        d["objects"][obj] = rand_pose(rng)
    return State.from_dict(d)


def _changed_blocks(blocks, a: torch.Tensor, b: torch.Tensor) -> set[str]:
    out, i = set(), 0
    for name, size in blocks:
        if not torch.allclose(a[i : i + size], b[i : i + size]):
            out.add(name)
        i += size
    return out


EXTRACTOR_VARIANTS = [
    lambda: (RelativeFrameChain(SKILLS, facts=FACTS, include_gripper=True), "attach", False),
    lambda: (RelativeFrameChain(SKILLS, facts=FACTS, rotation="logmap", fold=True), "attach", False),
    lambda: (EdgeFeature.for_skills(SKILLS, facts=FACTS), "attach", True),
    lambda: (EdgeFeature.for_skills(SKILLS, facts=FACTS, fold=True, current_positions=True), "start", True),
    lambda: (EdgeFeature.for_skills(SKILLS, facts=FACTS, fold=True, skill_views="all"), "attach", True),
    lambda: (EdgeFeature.for_skills(SKILLS, facts=FACTS, rotation="logmap", chain_translation="in_next"), "pick", True),
    lambda: (FullState(["cap", "peg"], facts=FACTS, with_goal=True), "pick", True),
    lambda: (RelativeFrameChain(SKILLS, facts=FACTS, fold=True, fact_joint=True), "pick", False),
    lambda: (EdgeFeature.for_skills(SKILLS, facts=FACTS, fold=True, skill_views="all", fact_joint=True), "pick", True),
    lambda: (EdgeFeature.for_skills(SKILLS, facts=FACTS, fold=True, fold_order=["peg", "ee"],
                                    current_positions=True, skill_views="all"), "start", True),
    lambda: (RelativeFrameChain(SKILLS, facts=FACTS, fold=True, fold_order=["cap"]), "attach", False),
]


@pytest.mark.parametrize("make", EXTRACTOR_VARIANTS)
def test_blocks_cover_the_feature_and_name_what_moves(make):
    feat, node, needs_goal = make()
    rng = np.random.default_rng(7)
    s, g = rand_state(rng), rand_state(rng)
    blocks = feat.blocks(node)
    names = [n for n, _ in blocks]
    assert sum(size for _, size in blocks) == feat.dim(node) and len(set(names)) == len(names)
    x = feat(s, node, g) if needs_goal else feat(s, node)
    # moving one object (in the current state) changes only blocks that name it
    for obj in ("ee", "cap", "peg"):
        s2 = _moved(s, obj, rng)
        x2 = feat(s2, node, g) if needs_goal else feat(s2, node)
        changed = _changed_blocks(blocks, x, x2)
        assert all(obj in n or "gripper" in n for n in changed), (obj, changed)
    # a fact changes only its own block(s)
    s3 = State.from_dict({**s.to_dict(), "facts": {"standing": True, "face": "top", "weight": 0.25}})
    x3 = feat(s3, node, g) if needs_goal else feat(s3, node)
    changed = {n.rsplit("/", 1)[-1] for n in _changed_blocks(blocks, x, x3)}
    assert changed == ({"face", "joint"} if feat.facts.joint else {"face"})
