"""The two applications: instance distributions, ground-truth rules, scripted expert in MuJoCo."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gtn_torch.backends.application import TaskFailedError, expert_rollout
from gtn_torch.backends.mujoco.apps import Assembly, BinSorting, make_application
from gtn_torch.backends.mujoco.apps import assembly as asm
from gtn_torch.backends.mujoco.apps import bin_sorting as bs
from gtn_torch.backends.mujoco.apps.poses import compose, inverse, pose, state_from, tool_down
from gtn_torch.errors import GtnInputError


def run_expert(app, be, seed):
    """The expert on instance ``seed``, with the demonstrator's variation (``rng = default_rng(seed)``)."""
    return expert_rollout(app, be, app.sample_instance(seed), rng=np.random.default_rng(seed), max_steps=10)


def find_seed(app, pred, start=0):
    for seed in range(start, start + 500):
        inst = app.sample_instance(seed)
        if pred(inst):
            return seed
    raise AssertionError("no seed with the wanted case")


@pytest.fixture(scope="module")
def assembly():
    app = Assembly()
    return app, app.make_backend()


@pytest.fixture(scope="module")
def bin_sorting():
    app = BinSorting()
    return app, app.make_backend()


# --- pure logic ---------------------------------------------------------------------------------------


def test_params_validation():
    with pytest.raises(GtnInputError, match="unknown keys"):
        Assembly({"p_stand": 0.5})
    with pytest.raises(GtnInputError, match="probability"):
        BinSorting({"p_corner": 1.5})
    with pytest.raises(GtnInputError, match="p_corner"):
        BinSorting({"p_corner": 0.7, "p_wall": 0.5})
    with pytest.raises(GtnInputError, match="unknown application"):
        make_application("kitchen")


def test_instances_reproducible_and_distribution_matches_params():
    app = BinSorting({"p_corner": 0.2, "p_wall": 0.5, "p_barcode_top": 0.3, "p_barcode_bottom": 0.1})
    a, b = app.sample_instance(7), app.sample_instance(7)
    assert np.allclose(a.initial.objects["box"].numpy(), b.initial.objects["box"].numpy())
    n = 1500
    cases = [app.sample_instance(s).info for s in range(n)]
    for key, want, pred in [
        ("corner", 0.2, lambda i: i["case"].startswith("corner")),
        ("wall", 0.5, lambda i: i["case"].startswith("wall")),
        ("top", 0.3, lambda i: i["barcode"] == "top"),
        ("bottom", 0.1, lambda i: i["barcode"] == "bottom"),
    ]:
        freq = sum(pred(i) for i in cases) / n
        assert abs(freq - want) < 4 * math.sqrt(want * (1 - want) / n), key
    # the sampled case agrees with the rule's classification of the sampled pose
    for info, s in zip(cases[:300], range(300)):
        inst = app.sample_instance(s)
        box, src = inst.initial.objects["box"].numpy(), inst.initial.objects["source_bin"].numpy()
        corner = bs.corner_of(box, src)
        if info["case"].startswith("corner"):
            assert corner == info["case"][-2:]
        else:
            assert corner is None and bs.pick_branch(box, src) == info["case"]
        assert bs.barcode_face(box) == info["barcode"]


def test_assembly_distribution_and_cases():
    app = Assembly({"p_standing": 0.6, "p_boundary": 0.5, "p_inspection_ok": 0.25})
    n = 1200
    infos = [app.sample_instance(s) for s in range(n)]
    standing = sum(i.info["case"].startswith("standing") for i in infos) / n
    boundary = sum(i.info["case"] == "standing_boundary" for i in infos) / n
    ok = sum(i.info["target"] == "peg" for i in infos) / n
    for freq, want in [(standing, 0.6), (boundary, 0.3), (ok, 0.25)]:
        assert abs(freq - want) < 4 * math.sqrt(want * (1 - want) / n)
    for inst in infos[:200]:
        cap = inst.initial.objects["cap"].numpy()
        kind = asm.cap_orientation(cap)
        assert kind == ("standing" if inst.info["case"].startswith("standing") else "lying")
        platform = inst.initial.objects["platform"].numpy()
        assert asm.at_boundary(cap, platform) == (inst.info["case"] == "standing_boundary")
        assert app.target_of(inst.goal) == inst.info["target"]
        assert not app.is_solved(inst.initial, inst.goal)


def _held_state(app, ee, obj_name, obj_pose, facts=None):
    fixtures = app.fixture_poses()
    return state_from(ee, 1.0, {obj_name: obj_pose, **fixtures}, facts or {})


def test_assembly_rules_on_constructed_states():
    """The paper's example (standing cap -> pallet: pick, translate, pick, drop) and the other branches,
    on hand-made states (the cap's pose relative to the hand as each skill leaves it); the fixtures at
    their nominal poses (moved fixtures: tests/test_assembly_fixtures.py)."""
    app = Assembly({"fixture_jitter": 0.0})
    fx = app.fixture_poses()
    from scipy.spatial.transform import Rotation

    inst = app.sample_instance(
        find_seed(app, lambda i: i.info["case"] == "standing" and i.info["target"] == "pallet")
    )
    goal = inst.goal
    s0 = inst.initial
    assert app.expert_decision(s0, goal) == ("pick", "standing")
    cap = s0.objects["cap"].numpy()
    ee = pose(cap[:3] + [0, 0, 0.004], tool_down(0.0))
    assert app.expert_decision(_held_state(app, ee, "cap", cap), goal) == ("translate", "default")
    cap_b = pose([0.55, asm.BOUNDARY_Y, asm.PLATFORM_TOP + asm.CAP_HALF], Rotation.identity())
    s_b = state_from(asm.HOME_EE, 0.0, {"cap": cap_b, **fx}, {})
    assert app.expert_decision(s_b, goal) == ("pick", "boundary")
    ee_side = pose(cap_b[:3], asm.R_SIDE)
    assert app.expert_decision(_held_state(app, ee_side, "cap", cap_b), goal) == ("drop", "from_side")
    # solved in the pallet, lying, released
    cap_p = goal.objects["cap"].numpy()
    assert app.expert_decision(state_from(asm.HOME_EE, 0.0, {"cap": cap_p, **fx}), goal) is None
    # the same standing cap with the peg as goal: pick, attach
    peg_goal = app.sample_instance(find_seed(app, lambda i: i.info["target"] == "peg")).goal
    assert app.expert_decision(s_b, peg_goal) == ("pick", "standing")
    assert app.expert_decision(_held_state(app, ee, "cap", cap), peg_goal) == ("attach", "default")
    # lying cap: pick lying; held lying -> re_orient toward the peg, drop from the top into the pallet
    lying = pose(
        [0.55, 0.0, asm.PLATFORM_TOP + asm.CAP_HALF],
        Rotation.from_euler("z", math.pi / 2) * Rotation.from_euler("y", -math.pi / 2),
    )
    s_l = state_from(asm.HOME_EE, 0.0, {"cap": lying, **fx})
    assert app.expert_decision(s_l, peg_goal) == ("pick", "lying")
    ee_l = pose(lying[:3], tool_down(0.0))  # opening toward +y = tool +x
    assert app.expert_decision(_held_state(app, ee_l, "cap", lying), peg_goal) == (
        "re_orient",
        "opening_left",
    )
    ee_r = pose(lying[:3], tool_down(math.pi))
    assert app.expert_decision(_held_state(app, ee_r, "cap", lying), peg_goal) == (
        "re_orient",
        "opening_right",
    )
    assert app.expert_decision(_held_state(app, ee_l, "cap", lying), goal) == ("drop", "from_top")
    # a cap on the floor cannot be recovered
    floor = pose([0.3, 0.3, 0.022], Rotation.identity())
    with pytest.raises(TaskFailedError):
        app.expert_decision(state_from(asm.HOME_EE, 0.0, {"cap": floor, **fx}), goal)


def test_bin_rules_on_constructed_states():
    """The paper's example (corner, barcode on top: press_shift, pick_bin, flip, scan, drop_bin)."""
    from scipy.spatial.transform import Rotation

    app = BinSorting({"fixture_jitter": 0.0})  # hand-made states at the nominal layout
    fx = app.fixture_poses()
    seed = find_seed(
        app,
        lambda i: i.info["case"] == "corner_pn" and i.info["barcode"] == "top" and i.info["product"] == "A",
    )
    inst = app.sample_instance(seed)
    goal = inst.goal
    assert app.expert_decision(inst.initial, goal) == ("press_shift", "corner_pn")
    free = pose(bs.SRC_POS + [0.0, 0.0, bs.BOX_HALF], Rotation.identity())
    s1 = state_from(bs.HOME_EE, 0.0, {"box": free, **fx}, {"scanned": False})
    assert app.expert_decision(s1, goal) == ("pick_bin", "centre")
    ee = pose(free[:3] + [0, 0, bs.BOX_HALF], tool_down(0.0))
    assert app.expert_decision(_held_state(app, ee, "box", free, {"scanned": False}), goal) == (
        "flip",
        "default",
    )
    side = pose(free[:3], Rotation.from_euler("x", math.pi / 2))
    assert app.expert_decision(_held_state(app, ee, "box", side, {"scanned": False}), goal) == (
        "scan",
        "default",
    )
    assert app.expert_decision(_held_state(app, ee, "box", side, {"scanned": True}), goal) == (
        "drop_bin",
        "default",
    )
    in_bin = pose(bs.TGT_POS + [0, 0, bs.BOX_HALF], Rotation.identity())
    assert (
        app.expert_decision(state_from(bs.HOME_EE, 0.0, {"box": in_bin, **fx}, {"scanned": True}), goal)
        is None
    )
    # not scanned: dropping it is not success
    assert not app.is_solved(state_from(bs.HOME_EE, 0.0, {"box": in_bin, **fx}, {"scanned": False}), goal)
    # wall branches
    for wall, off in [("xp", (0.09, 0)), ("xn", (-0.09, 0)), ("yp", (0, 0.09)), ("yn", (0, -0.09))]:
        b = pose(bs.SRC_POS + [off[0], off[1], bs.BOX_HALF], Rotation.identity())
        s = state_from(bs.HOME_EE, 0.0, {"box": b, **fx}, {"scanned": False})
        assert app.expert_decision(s, goal) == ("pick_bin", f"wall_{wall}")


def test_grasp_transform_roundtrip():
    a = pose([0.1, 0.2, 0.3], tool_down(0.4))
    b = pose([0.5, -0.1, 0.2], tool_down(-1.0))
    assert np.allclose(compose(a, compose(inverse(a), b)), b, atol=1e-12)


# --- the expert in MuJoCo ------------------------------------------------------------------------------


def test_assembly_expert_solves_paper_example_and_lying_to_peg(assembly):
    app, be = assembly
    seed = find_seed(app, lambda i: i.info["case"] == "standing" and i.info["target"] == "pallet")
    run = run_expert(app, be, seed)
    assert run.plan == [
        ("pick", "standing"),
        ("translate", "default"),
        ("pick", "boundary"),
        ("drop", "from_side"),
    ]
    assert run.solved and all(step.effect_reached for step in run.steps)
    seed = find_seed(app, lambda i: i.info["case"].startswith("lying") and i.info["target"] == "peg")
    run = run_expert(app, be, seed)
    assert [skill for skill, _ in run.plan] == ["pick", "re_orient", "pick", "attach"]
    assert run.solved and all(step.effect_reached for step in run.steps)


def test_bin_expert_solves_paper_example_and_sort(bin_sorting):
    app, be = bin_sorting
    seed = find_seed(
        app,
        lambda i: (
            i.info["case"].startswith("corner") and i.info["barcode"] == "top" and i.info["product"] == "A"
        ),
    )
    run = run_expert(app, be, seed)
    assert [skill for skill, _ in run.plan] == ["press_shift", "pick_bin", "flip", "scan", "drop_bin"]
    assert run.solved and all(step.effect_reached for step in run.steps)
    seed = find_seed(
        app,
        lambda i: (
            i.info["case"].startswith("wall") and i.info["product"] == "B" and i.info["barcode"] != "top"
        ),
    )
    run = run_expert(app, be, seed)
    assert [skill for skill, _ in run.plan] == ["pick_bin", "scan", "sort"]
    assert run.solved and all(step.effect_reached for step in run.steps)


def _rates(app, be, seeds):
    solved, per = 0, {}
    for seed in seeds:
        run = run_expert(app, be, seed)
        solved += run.solved
        for step in run.steps:
            n, k = per.get(step.decision, (0, 0))
            per[step.decision] = (n + 1, k + int(step.effect_reached))
    return solved / len(seeds), per


@pytest.mark.slow
@pytest.mark.parametrize("name", ["assembly", "bin_sorting"])
def test_expert_success_rates_many_seeds(name):
    app = make_application(name)
    be = app.make_backend()
    rate, per = _rates(app, be, range(1000, 1100))
    print(name, rate, per)
    # target 0.98 (bin sorting measures 1.0 here and on its tuning seeds 5000-5099: docs/bin_sorting.md)
    assert rate >= 0.98
    total = sum(n for n, _ in per.values())
    assert sum(k for _, k in per.values()) / total >= 0.95
    for dec, (n, k) in per.items():
        assert k / n >= 0.8, (dec, n, k)  # a broken branch shows; rare branches have few samples
