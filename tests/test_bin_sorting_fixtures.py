"""The bin-sorting cell with fixtures that move between problems (issue 9): sampling, frames, physics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gtn_torch.backends.mujoco.apps import BinSorting
from gtn_torch.backends.mujoco.apps import bin_sorting as bs
from gtn_torch.backends.mujoco.apps.fixtures import fixture_yaw, to_world
from gtn_torch.backends.mujoco.apps.poses import pose, state_from
from gtn_torch.errors import GtnInputError


def _np(t):
    return t.numpy() if hasattr(t, "numpy") else np.asarray(t)


def _nominal_box(seed: int, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """Today's (fixed-fixture) box start and goal poses of ``seed``, drawn independently here in the same
    order as the cell's sampler documents it (world constants, no frames)."""
    rng = np.random.default_rng(seed)
    u = rng.random()
    lim = bs.SRC_HALF - bs.WALL_NEAR - 0.008
    if u < p["p_corner"]:
        corner = bs.CORNERS[int(rng.integers(4))]
        sx, sy = (1 if corner[0] == "p" else -1), (1 if corner[1] == "p" else -1)
        off = np.array([sx * (bs.SRC_HALF - rng.uniform(0.032, 0.05)), sy * (bs.SRC_HALF - rng.uniform(0.032, 0.05))])
        yaw = math.radians(rng.uniform(-10, 10))
    elif u < p["p_corner"] + p["p_wall"]:
        wall = bs.WALLS[int(rng.integers(4))]
        d = bs.SRC_HALF - rng.uniform(0.032, 0.05)
        t = rng.uniform(-lim, lim)
        sign = 1 if wall[1] == "p" else -1
        off = np.array([sign * d, t]) if wall[0] == "x" else np.array([t, sign * d])
        yaw = math.radians(rng.uniform(-10, 10))
    else:
        off = rng.uniform(-lim, lim, 2)
        yaw = rng.uniform(-math.pi / 4, math.pi / 4)
    v = rng.random()
    if v < p["p_barcode_top"]:
        face_rot = Rotation.identity()
    elif v < p["p_barcode_top"] + p["p_barcode_bottom"]:
        face_rot = Rotation.from_euler("x", math.pi)
    else:
        k = int(rng.integers(4))
        face_rot = Rotation.from_euler("z", k * math.pi / 2) * Rotation.from_euler("x", math.pi / 2)
    product = "A" if rng.random() < p["p_product_a"] else "B"
    box0 = pose(
        [bs.SRC_POS[0] + off[0], bs.SRC_POS[1] + off[1], bs.SRC_POS[2] + bs.BOX_HALF + 0.0005],
        Rotation.from_euler("z", yaw) * face_rot,
    )
    if product == "A":
        goal = pose(bs.TGT_POS + [0, 0, bs.BOX_HALF], Rotation.identity())
    else:
        goal = pose([*bs.SLOTS[int(rng.integers(6))], bs.SORT_POS[2] + bs.BOX_HALF], Rotation.identity())
    return box0, goal


def test_zero_jitter_reproduces_the_fixed_fixture_problems_bit_identically():
    app = BinSorting({"fixture_jitter": 0.0})
    nominal = bs.fixture_poses()
    for seed in range(60):
        inst = app.sample_instance(seed)
        # through the same State conversion as the cell's (it normalises quaternions)
        box0, goal = (
            _np(state_from(bs.HOME_EE, 0.0, {"box": b}).objects["box"]) for b in _nominal_box(seed, app.params)
        )
        assert np.array_equal(_np(inst.initial.objects["box"]), box0)
        assert np.array_equal(_np(inst.goal.objects["box"]), goal)
        for name, p in nominal.items():
            assert np.array_equal(_np(inst.initial.objects[name]), p)
            assert np.array_equal(_np(inst.goal.objects[name]), p)


def test_sampled_fixtures_within_ranges_differ_between_seeds_and_do_not_overlap():
    app = BinSorting()
    nominal = bs.fixture_poses()
    seen = {n: [] for n in nominal}
    for seed in range(200):
        inst = app.sample_instance(seed)
        poses = {n: _np(inst.initial.objects[n]) for n in nominal}
        assert bs.layout_clear(poses)
        for n, p in poses.items():
            r = bs.FIXTURE_RANGES[n]
            assert np.all(np.abs(p[:2] - nominal[n][:2]) <= r.xy_m + 1e-12) and p[2] == nominal[n][2]
            assert abs(math.degrees(fixture_yaw(p))) <= r.yaw_deg + 1e-9
            assert np.array_equal(p, _np(inst.goal.objects[n]))
            seen[n].append(p)
        # the box starts inside the moved source bin, the goal inside the moved target bin / on the table
        box = _np(inst.initial.objects["box"])
        assert bs.in_source_bin(box[:3], poses["source_bin"])
        if inst.info["product"] == "A":
            assert bs.in_target_bin(_np(inst.goal.objects["box"])[:3] + [0, 0, 0.001], poses["target_bin"])
        else:
            assert bs.on_sort_table(_np(inst.goal.objects["box"])[:3], poses["sort_area"])
    for n, ps in seen.items():
        ps = np.array(ps)
        assert np.ptp(ps[:, 0]) > bs.FIXTURE_RANGES[n].xy_m  # they really move, seed to seed
    # the sampled case still agrees with perception in the moved bin's frame
    for seed in range(200):
        inst = app.sample_instance(seed)
        box, src = _np(inst.initial.objects["box"]), _np(inst.initial.objects["source_bin"])
        case = inst.info["case"]
        if case.startswith("corner"):
            assert bs.corner_of(box, src) == case[-2:]
        else:
            assert bs.corner_of(box, src) is None and bs.pick_branch(box, src) == case


@pytest.mark.parametrize("bad", [-0.1, 3.5, float("nan"), float("inf"), "1", None, True])
def test_bad_fixture_jitter_is_a_clear_error(bad):
    with pytest.raises(GtnInputError, match="fixture_jitter"):
        BinSorting({"fixture_jitter": bad})


def test_ood_params_are_valid_and_wider():
    ood = BinSorting.ood_params()
    assert ood["fixture_jitter"] == 1.5 and ood["wall_yaw_deg"] > BinSorting.default_params()["wall_yaw_deg"]
    app = BinSorting(ood)
    yaws = []
    for seed in range(300):
        inst = app.sample_instance(seed)
        if inst.info["case"] != "centre" and inst.info["barcode"] in ("top", "bottom"):
            box, src = _np(inst.initial.objects["box"]), _np(inst.initial.objects["source_bin"])
            yaws.append(abs(math.degrees(bs.box_square_yaw(box, src))))
    assert max(yaws) > 15 and max(yaws) <= 30 + 1e-6


def test_sort_effect_agrees_with_the_task_test_25mm_from_the_slot():
    app = BinSorting()
    seed = next(s for s in range(200) if app.sample_instance(s).info["product"] == "B")
    inst = app.sample_instance(seed)
    fx = {n: _np(inst.goal.objects[n]) for n in bs.FIXTURES}
    g = _np(inst.goal.objects["box"])
    sort_yaw = fixture_yaw(fx["sort_area"])
    for d, want in [(0.025, False), (0.010, True)]:
        box = pose(g[:3] + [d, 0, 0], Rotation.from_euler("z", sort_yaw))
        after = state_from(bs.HOME_EE, 0.0, {"box": box, **fx}, {"scanned": True})
        before = state_from(bs.HOME_EE, 1.0, {"box": box + [0, 0, 0.1, 0, 0, 0, 0], **fx}, {"scanned": True})
        assert app.is_solved(after, inst.goal) is want
        assert app.skill_effect_reached("sort", "default", before, after, inst.goal) is want
    # the box square to the world but not to a turned table is not "square to the rows"
    if abs(math.degrees(sort_yaw)) > 15:
        after = state_from(bs.HOME_EE, 0.0, {"box": pose(g[:3], Rotation.identity()), **fx}, {"scanned": True})
        assert not app.is_solved(after, inst.goal)


# --- in MuJoCo ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cell():
    app = BinSorting()
    return app, app.make_backend()


def _instance_with(app, pred, start=0):
    for seed in range(start, start + 2000):
        inst = app.sample_instance(seed)
        if pred(inst):
            return inst
    raise AssertionError("no such instance")


def test_mujoco_bodies_are_where_the_state_says(cell):
    import mujoco

    app, be = cell
    inst = app.sample_instance(3)
    s = be.reset(inst)
    for name in ("scanner", "source_bin", "target_bin"):
        bid = mujoco.mj_name2id(be.model, mujoco.mjtObj.mjOBJ_BODY, name)
        want = _np(inst.initial.objects[name])
        assert np.allclose(be.data.xpos[bid], want[:3], atol=1e-9)
        assert np.allclose(_np(s.object_pose(name)), want, atol=1e-9)
    # the scanner's window geom really moved with it (an independent read of the physics)
    gid = mujoco.mj_name2id(be.model, mujoco.mjtObj.mjOBJ_GEOM, "scanner_window")
    assert np.allclose(be.data.geom_xpos[gid][:2], _np(inst.initial.objects["scanner"])[:2], atol=1e-9)


def _run(app, be, inst, max_steps=8):
    s = be.reset(inst)
    rng = np.random.default_rng(inst.seed)
    log = []
    for _ in range(max_steps):
        dec = app.expert_decision(s, inst.goal)
        if dec is None:
            break
        out = be.execute(app.expert_reference(*dec, s, inst.goal, rng))
        log.append((dec, app.skill_effect_reached(*dec, s, out.final_state, inst.goal), out.final_state))
        s = out.final_state
    return s, log


@pytest.mark.slow
def test_expert_drops_into_a_moved_target_bin_after_scanning_at_a_moved_scanner(cell):
    app, be = cell
    full = bs.FIXTURE_RANGES

    def far(inst):
        t, sc = _np(inst.initial.objects["target_bin"]), _np(inst.initial.objects["scanner"])
        return (
            inst.info["product"] == "A"
            and inst.info["barcode"] != "top"
            and inst.info["case"] == "centre"
            and np.max(np.abs(t[:2] - bs.TGT_POS[:2])) > 0.75 * full["target_bin"].xy_m
            and np.max(np.abs(sc[:2] - bs.SCANNER_POS[:2])) > 0.6 * full["scanner"].xy_m
        )

    inst = _instance_with(app, far)
    s, log = _run(app, be, inst)
    assert [d[0] for d, _, _ in log] == ["pick_bin", "scan", "drop_bin"] and all(ok for _, ok, _ in log)
    scanned = log[1][2]
    assert scanned.facts["scanned"]  # latched at the moved scanner
    box = _np(scanned.object_pose("box"))
    sc = _np(inst.initial.objects["scanner"])
    assert np.linalg.norm(box[:3] - to_world(sc, bs.SCAN_ZONE_LOCAL)) < bs.SCAN_ZONE_HALF
    assert app.is_solved(s, inst.goal)
    box, tgt = _np(s.object_pose("box")), _np(inst.initial.objects["target_bin"])
    q = Rotation.from_quat(tgt[[4, 5, 6, 3]]).inv().apply(box[:3] - tgt[:3])
    assert np.all(np.abs(q[:2]) < bs.TGT_HALF) and 0 < q[2] < bs.TGT_WALL_H


@pytest.mark.slow
def test_expert_sorts_into_a_slot_of_a_turned_sort_area(cell):
    app, be = cell

    def turned(inst):
        return (
            inst.info["product"] == "B"
            and inst.info["barcode"] != "top"
            and inst.info["case"] == "centre"
            and abs(math.degrees(fixture_yaw(_np(inst.initial.objects["sort_area"])))) > 10
        )

    inst = _instance_with(app, turned)
    s, log = _run(app, be, inst)
    assert [d[0] for d, _, _ in log] == ["pick_bin", "scan", "sort"] and all(ok for _, ok, _ in log)
    assert app.is_solved(s, inst.goal)
    sort = _np(inst.initial.objects["sort_area"])
    slot = to_world(sort, np.array([*bs.SLOTS_LOCAL[inst.info["slot"]], 0.0]))
    box = _np(s.object_pose("box"))
    assert np.linalg.norm(box[:2] - slot[:2]) < 0.02
    assert abs(bs.box_square_yaw(box, sort)) < math.radians(15)
