"""The assembly cell's fixtures move between problems (platform, peg, pallet): the sampler, MuJoCo's
bodies, the expert at the ends of the ranges, the parameter's validation and the OOD split."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from gtn_torch.backends.application import expert_rollout
from gtn_torch.backends.base import TaskInstance
from gtn_torch.backends.mujoco.apps import Assembly
from gtn_torch.backends.mujoco.apps import assembly as asm
from gtn_torch.backends.mujoco.apps.assembly import instances
from gtn_torch.backends.mujoco.apps.fixtures import fixture_yaw, to_local, to_world
from gtn_torch.backends.mujoco.apps.poses import axis_world, compose, inverse, pose, rot, yaw_of
from gtn_torch.errors import GtnInputError
from gtn_torch.state import State

FIXTURES = ("platform", "peg", "pallet")

# the cap's start and goal poses of the fixed cell (recorded from the code before the fixtures moved;
# Python's float repr round-trips, so these are bit-exact): seed -> (case, target, cap0, goal cap)
FIXED_CELL = {
    0: ("lying_right", "peg",
        [0.5136876171542576, -0.05801668373657651, 0.2225, 0.6214777314203579, -0.33729131229340265,
         -0.6214777314203578, -0.3372913122934027],
        [0.42, 0.28, 0.172, 1.0, 0.0, 0.0, 0.0]),
    1: ("lying_left", "pallet",
        [0.5229743651447671, 0.05383793365646926, 0.2225, 0.5260351920360004, 0.4725325139497263,
         -0.5260351920360002, 0.4725325139497264],
        [0.42, -0.28, 0.10200000000000001, 0.7071067811865476, 0.0, -0.7071067811865475, 0.0]),
    2: ("standing_boundary", "pallet",
        [0.5223532753708078, -0.09799899474034346, 0.2225, 0.9994908212023145, 0.0, 0.0, 0.03190765319360125],
        [0.42, -0.28, 0.10200000000000001, 0.7071067811865476, 0.0, -0.7071067811865475, 0.0]),
    8: ("standing", "peg",
        [0.5809694042238026, 0.05178551163747025, 0.2225, 0.996343531302018, 0.0, 0.0, -0.0854375071770283],
        [0.42, 0.28, 0.172, 1.0, 0.0, 0.0, 0.0]),
    22: ("standing_boundary", "peg",
         [0.5672553350080737, -0.09940662955256052, 0.2225, 0.9976826107312563, 0.0, 0.0, 0.06803975488245458],
         [0.42, 0.28, 0.172, 1.0, 0.0, 0.0, 0.0]),
}


@pytest.fixture(scope="module")
def fixed():
    app = Assembly({"fixture_jitter": 0.0})
    return app, app.make_backend()


def _np(state: State, name: str) -> np.ndarray:
    return state.objects[name].numpy().astype(np.float64)


def run_expert(app, be, inst):
    """The expert from ``inst``, with the demonstrator's variation (``rng = default_rng(inst.seed)``)."""
    return expert_rollout(app, be, inst, rng=np.random.default_rng(inst.seed), max_steps=10)


def moved(inst: TaskInstance, **new: np.ndarray) -> TaskInstance:
    """``inst`` with fixtures moved to ``new`` (name -> (7,)); the cap keeps its pose in the platform's
    frame, the goal's cap its pose in the target fixture's frame."""
    def swap(state: State, cap_frame: str) -> State:
        objs = {k: v.numpy().astype(np.float64) for k, v in state.objects.items()}
        cap = to_world(new.get(cap_frame, objs[cap_frame]), to_local(objs[cap_frame], objs["cap"]))
        objs.update(new)
        objs["cap"] = cap
        return State(ee_pose=state.ee_pose, gripper=state.gripper,
                     objects={k: torch.tensor(v) for k, v in objs.items()}, facts=dict(state.facts))

    return TaskInstance(initial=swap(inst.initial, "platform"), goal=swap(inst.goal, inst.info["target"]),
                        seed=inst.seed, info=dict(inst.info))


def shifted(name: str, dx: float, dy: float, dyaw_deg: float) -> np.ndarray:
    p0 = asm.fixture_poses()[name]
    return pose(p0[:3] + [dx, dy, 0.0], Rotation.from_euler("z", math.radians(dyaw_deg)) * rot(p0[3:]))


def find(app, pred, start=0):
    for seed in range(start, start + 500):
        inst = app.sample_instance(seed)
        if pred(inst):
            return inst
    raise AssertionError("no seed with the wanted case")


def geom_pos(be, name: str) -> np.ndarray:
    import mujoco

    return be.data.geom_xpos[mujoco.mj_name2id(be.model, mujoco.mjtObj.mjOBJ_GEOM, name)].copy()


# --- the sampler ---------------------------------------------------------------------------------------


def test_zero_jitter_gives_the_fixed_cells_problems_bit_for_bit():
    app = Assembly({"fixture_jitter": 0.0})
    nominal = asm.fixture_poses()
    for seed, (case, target, cap0, goal_cap) in FIXED_CELL.items():
        inst = app.sample_instance(seed)
        assert (inst.info["case"], inst.info["target"]) == (case, target)
        assert inst.initial.objects["cap"].numpy().tolist() == cap0
        assert inst.goal.objects["cap"].numpy().tolist() == goal_cap
        for name in FIXTURES:
            assert inst.initial.objects[name].numpy().tolist() == nominal[name].tolist()
            assert inst.goal.objects[name].numpy().tolist() == nominal[name].tolist()


def test_sampled_fixtures_stay_in_their_ranges_differ_between_seeds_and_carry_the_cap():
    app, fixed_app = Assembly(), Assembly({"fixture_jitter": 0.0})
    nominal = asm.fixture_poses()
    d = {n: [] for n in FIXTURES}
    for seed in range(150):
        inst, ref = app.sample_instance(seed), fixed_app.sample_instance(seed)
        for name in FIXTURES:
            f = _np(inst.initial, name)
            assert np.array_equal(f, _np(inst.goal, name))
            r = asm.FIXTURE_RANGES[name]
            dx, dy = f[:2] - nominal[name][:2]
            dyaw = math.degrees(fixture_yaw(f))
            assert abs(dx) <= r.xy_m + 1e-12 and abs(dy) <= r.xy_m + 1e-12 and abs(dyaw) <= r.yaw_deg + 1e-9
            assert f[2] == nominal[name][2] and axis_world(f[3:], 2)[2] > 1 - 1e-12  # upright, same height
            d[name].append([dx, dy, dyaw])
        # the cap's draws are the fixed cell's, in the platform's frame; the goal's in the target's frame
        assert np.allclose(to_local(_np(inst.initial, "platform"), _np(inst.initial, "cap")),
                           to_local(_np(ref.initial, "platform"), _np(ref.initial, "cap")), atol=1e-12)
        t = inst.info["target"]
        assert np.allclose(compose(inverse(_np(inst.goal, t)), _np(inst.goal, "cap")),
                           compose(inverse(_np(ref.goal, t)), _np(ref.goal, "cap")), atol=1e-12)
        # perception agrees with the case in the moved platform's frame, and the layout leaves room
        platform = _np(inst.initial, "platform")
        assert asm.on_platform(_np(inst.initial, "cap")[:3], platform)
        assert asm.at_boundary(_np(inst.initial, "cap"), platform) == (inst.info["case"] == "standing_boundary")
        assert app.target_of(inst.goal) == t
        assert instances.layout_clear({n: _np(inst.initial, n) for n in FIXTURES})
    for name in FIXTURES:
        a = np.abs(np.array(d[name]))
        r = asm.FIXTURE_RANGES[name]
        # the ranges are used (not a constant offset): spread over most of the range, in both directions
        assert a[:, :2].max() > 0.9 * r.xy_m and a[:, 2].max() > 0.9 * r.yaw_deg, name
        assert np.array(d[name])[:, 0].min() < 0 < np.array(d[name])[:, 0].max()
        assert len({tuple(np.round(x, 9)) for x in d[name]}) == 150


def test_the_layout_check_refuses_a_pallet_under_the_platform():
    fx = asm.fixture_poses()
    assert instances.layout_clear(fx)
    fx["pallet"] = shifted("pallet", 0.0, 0.08, 30.0)  # its corner reaches under the platform's -y edge
    assert not instances.layout_clear(fx)


def test_bad_fixture_jitter_is_refused_naming_the_key():
    for bad in (-0.1, 3.5, float("nan"), float("inf"), "high", True, None):
        with pytest.raises(GtnInputError, match="fixture_jitter"):
            Assembly({"fixture_jitter": bad})
    Assembly({"fixture_jitter": 0}), Assembly({"fixture_jitter": 3.0})


def test_ood_split_moves_fixtures_further_and_widens_the_cap():
    ood = Assembly.ood_params()
    assert ood["fixture_jitter"] == 1.5 and set(ood) <= set(Assembly.default_params())
    assert ood["lying_cone_deg"] > Assembly.default_params()["lying_cone_deg"]
    app = Assembly(ood)
    beyond, wide = 0, 0
    for seed in range(200):
        inst = app.sample_instance(seed)
        f = _np(inst.initial, "peg")
        beyond += bool(np.abs(f[:2] - asm.fixture_poses()["peg"][:2]).max() > asm.FIXTURE_RANGES["peg"].xy_m)
        if inst.info["case"].startswith("lying"):
            opening = rot(_np(inst.initial, "platform")[3:]).inv().apply(-asm.cap_axis(_np(inst.initial, "cap")))
            wide += abs(abs(math.degrees(math.atan2(opening[1], opening[0]))) - 90) > 40
    assert beyond > 20 and wide > 5


# --- MuJoCo and the expert ------------------------------------------------------------------------------


def test_mujoco_bodies_are_where_the_state_says():
    app = Assembly()
    be = app.make_backend()
    inst = app.sample_instance(3)
    s = be.reset(inst)
    peg, pallet, platform = (_np(inst.initial, n) for n in ("peg", "pallet", "platform"))
    assert not np.allclose(peg, asm.fixture_poses()["peg"])
    for name in FIXTURES:
        assert np.allclose(_np(s, name), _np(inst.initial, name), atol=1e-9)
    # the geoms (in the world, as MuJoCo placed them) sit in the fixtures' frames as the MJCF put them
    assert np.allclose(geom_pos(be, "peg_post"), to_world(peg, np.array([0, 0, asm.scene.PEG_HEIGHT / 2])))
    assert np.allclose(geom_pos(be, "peg_stand"), to_world(peg, np.array([0, 0, -peg[2] / 2])))
    wall = to_world(pallet, np.array([asm.PALLET_INNER + 0.005, 0, asm.PALLET_WALL_H / 2]))
    assert np.allclose(geom_pos(be, "pallet_wall_xp"), wall)
    assert np.allclose(geom_pos(be, "platform_geom"), to_world(platform, np.array([0, 0, -asm.PLATFORM_TOP / 2])))
    # the cap rests on the moved platform where the problem put it
    assert np.allclose(_np(s, "cap")[:3], _np(inst.initial, "cap")[:3], atol=2e-3)


def test_expert_seats_the_cap_on_a_peg_moved_by_the_full_range(fixed):
    app, be = fixed
    inst = find(app, lambda i: i.info["case"] == "standing" and i.info["target"] == "peg")
    peg = shifted("peg", 0.08, 0.08, 30.0)
    run = run_expert(app, be, moved(inst, peg=peg))
    assert [skill for skill, _ in run.plan] == ["pick", "attach"] and all(st.effect_reached for st in run.steps)
    assert run.solved
    s = run.final_state
    # physically: the cap's centre over the post as MuJoCo has it, seated, square to the post
    cap = _np(s, "cap")
    post = geom_pos(be, "peg_post")
    assert np.linalg.norm(cap[:2] - post[:2]) < 0.004
    # the cap's walls stand on the stand's top face (the post fits inside only when square to it)
    assert abs(cap[2] - (post[2] - asm.scene.PEG_HEIGHT / 2 + asm.CAP_HALF)) < 0.003
    turn = math.degrees(yaw_of(rot(cap[3:]), 0)) - 30.0
    assert abs((turn + 45) % 90 - 45) < 6


def test_expert_drops_into_a_moved_pallet_from_a_moved_platform(fixed):
    """The paper's example (standing -> pallet: pick, translate, pick at the boundary, drop from the side)
    on a platform moved by its full range and a pallet moved by its full range."""
    app, be = fixed
    inst = find(app, lambda i: i.info["case"] == "standing" and i.info["target"] == "pallet")
    platform, pallet = shifted("platform", 0.03, -0.03, 10.0), shifted("pallet", 0.08, -0.08, -30.0)
    assert instances.layout_clear({"platform": platform, "pallet": pallet, "peg": asm.fixture_poses()["peg"]})
    run = run_expert(app, be, moved(inst, platform=platform, pallet=pallet))
    assert run.plan == [("pick", "standing"), ("translate", "default"), ("pick", "boundary"), ("drop", "from_side")]
    assert run.solved and all(st.effect_reached for st in run.steps)
    s = run.final_state
    # physically: inside the pallet's walls as MuJoCo has them, lying
    import mujoco

    gid = mujoco.mj_name2id(be.model, mujoco.mjtObj.mjOBJ_GEOM, "pallet_floor")
    floor_top = be.data.geom_xpos[gid] + [0.0, 0.0, be.model.geom_size[gid][2]]
    q = rot(pallet[3:]).inv().apply(_np(s, "cap")[:3] - floor_top)
    assert np.all(np.abs(q[:2]) < asm.PALLET_INNER - 0.01) and 0.0 < q[2] < asm.PALLET_WALL_H
    assert abs(asm.cap_axis(_np(s, "cap"))[2]) < 0.3


def test_expert_lays_a_lying_cap_into_a_pallet_turned_the_other_way(fixed):
    app, be = fixed
    inst = find(app, lambda i: i.info["case"].startswith("lying") and i.info["target"] == "pallet")
    pallet = shifted("pallet", -0.08, -0.08, 30.0)
    run = run_expert(app, be, moved(inst, pallet=pallet, platform=shifted("platform", -0.03, 0.03, -10.0)))
    assert run.plan == [("pick", "lying"), ("drop", "from_top")] and run.solved
    s = run.final_state
    assert np.linalg.norm(_np(s, "cap")[:2] - pallet[:2]) < 0.05


def test_describe_measures_the_edge_of_the_moved_platform():
    app = Assembly()
    n = 0
    for seed in range(60):
        inst = app.sample_instance(seed)
        if inst.info["case"] != "standing_boundary":
            continue
        text = " | ".join(app.describe(inst.initial, inst.goal))
        cm = float(text.split("centre ")[1].split(" cm")[0])
        assert "at the boundary" in text and 1.5 <= cm <= 2.7, text
        n += 1
    assert n >= 3


@pytest.mark.slow
@pytest.mark.parametrize(("split", "n", "bound"), [("default", 100, 0.98), ("ood", 50, 0.9)])
def test_expert_success_rate_with_moving_fixtures(split, n, bound):
    app = Assembly(Assembly.ood_params() if split == "ood" else {})
    be = app.make_backend()
    rate = sum(run_expert(app, be, app.sample_instance(seed)).solved for seed in range(5000, 5000 + n)) / n
    print(split, rate)
    assert rate >= bound
