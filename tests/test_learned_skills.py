"""Skills learned from a few scripted demonstrations, executed physically in MuJoCo."""

import dataclasses
import math
import sys
from pathlib import Path

import pytest
import torch

from gtn_torch.backends.mujoco.apps import make_application
from gtn_torch.backends.mujoco.demonstrator import generate_demonstrations
from gtn_torch.skills.library import SkillLibrary

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def _first_instance_with(app, pair, seeds):
    for seed in seeds:
        inst = app.sample_instance(seed)
        if app.expert_decision(inst.initial, inst.goal) == pair:
            return inst
    raise AssertionError(f"no instance starts with {pair}")


def test_learned_wall_pick_lifts_the_box():
    """Two demos of one wall pick -> TP-HSMM -> executed from a new instance: the box is held and lifted."""
    torch.set_num_threads(1)
    app = make_application("bin_sorting")
    pair = ("pick_bin", "wall_xp")
    demos = generate_demonstrations(app, seed=0, demos_per_branch=2, only=[pair], max_steps=1)
    assert len(demos) == 2
    spec = dataclasses.replace(app.skills["pick_bin"], branches=("wall_xp",))
    lib = SkillLibrary.fit({"pick_bin": spec}, demos)
    backend = app.make_backend()
    inst = _first_instance_with(app, pair, range(5000, 5200))
    state = backend.reset(inst)
    out = backend.execute(lib.reference(*pair, state))
    assert app.skill_effect_reached(*pair, state, out.final_state)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["bin_sorting", "assembly"])
def test_learned_skills_reach_their_effects(name):
    """The expert's decisions with learned skills (3 demos per branch, the main job's default): >= 95 % of all
    effects reached, >= 90 % of the tasks solved, and every (skill, branch) consistent with >= 90 % (a branch
    met a few times cannot show 95 % on its own: one-sided binomial test at the 1 % level)."""
    torch.set_num_threads(1)
    app = make_application(name)
    lib = SkillLibrary.fit(app.skills, generate_demonstrations(app, seed=0, demos_per_branch=3))
    from learned_skills import run_problems  # benchmarks/: the same rollout the benchmark measures

    ok, total, solved = run_problems(app, lib, range(1000, 1040))
    counts = {f"{s}/{b}": f"{ok[(s, b)]}/{total[(s, b)]}" for s, b in sorted(total)}
    print(name, "tasks solved", solved, "/ 40;", counts)
    from scipy.stats import binomtest

    assert sum(ok.values()) >= 0.95 * sum(total.values()), counts
    unlikely = [pair for pair in total if binomtest(ok[pair], total[pair], 0.9, alternative="less").pvalue < 0.01]
    assert not unlikely, {f"{s}/{b}": counts[f"{s}/{b}"] for s, b in unlikely}
    assert solved >= 0.9 * 40, solved


def test_symmetric_frames_are_canonical():
    """All 24 recorded orientations of one cube pose (and 4 of a square cap) give one frame."""
    from scipy.spatial.transform import Rotation

    from gtn_torch.geometry.symmetry import canonical_symmetric_pose
    from gtn_torch.geometry.symmetry import symmetry_rotations as _symmetry_rotations

    q = torch.tensor(Rotation.from_euler("xyz", [0.1, -0.05, 0.3]).as_quat(scalar_first=True))
    for group, n in (("cube", 24), ("square_z", 4)):
        G = torch.tensor(Rotation.from_matrix(_symmetry_rotations(group).numpy()).as_quat(scalar_first=True))
        assert len(G) == n
        # q * g for every symmetry g: physically the same object pose
        rq, rg = Rotation.from_quat(q.numpy(), scalar_first=True), Rotation.from_quat(G.numpy(), scalar_first=True)
        qs = torch.tensor((rq * rg).as_quat(scalar_first=True))
        poses = torch.cat([torch.zeros(n, 3, dtype=torch.float64), qs], 1)
        c = canonical_symmetric_pose(poses, group)
        assert torch.allclose(c, c[:1].expand_as(c), atol=1e-9)
        assert torch.allclose(c[0, 3:].abs(), q.abs(), atol=1e-9)  # the pose nearest the world axes


def test_skill_frames_canonicalise_nearest_the_symmetry_reference():
    """An upright square cap turned from -80 to 80 deg by a peg at 40 deg: with ``symmetry_reference="peg"``
    its frame's turn relative to the peg stays within 45 deg and changes only where the cap turns the
    other way round (once, at the peg's yaw - 45 deg); nearest the world axes it jumps where the cap
    passes +-45 deg. A reference that is not a plain object of the skill is refused."""
    from scipy.spatial.transform import Rotation

    from gtn_torch.errors import GtnInputError
    from gtn_torch.skills.library import skill_frames
    from gtn_torch.skills.spec import SkillSpec
    from gtn_torch.state import State

    def quat(deg):
        return list(Rotation.from_euler("z", deg, degrees=True).as_quat(scalar_first=True))

    turns = {}
    for ref in (None, "peg"):
        spec = SkillSpec("attach", ("cap", "peg"), object_symmetries=(("cap", "square_z"),), symmetry_reference=ref)
        rel = []
        for yaw in range(-80, 81, 2):
            objects = {"cap": [0.4, 0, 0.4, *quat(yaw)], "peg": [0.5, 0.1, 0.1, *quat(40)]}
            state = State([0.4, 0, 0.5, 1, 0, 0, 0], 1.0, objects)
            f = skill_frames(state, spec).numpy()
            r = Rotation.from_quat(f[2, 3:], scalar_first=True).inv() * Rotation.from_quat(f[1, 3:], scalar_first=True)
            rel.append(r.as_euler("zyx", degrees=True)[0])
        turns[ref] = rel
    jumps = lambda rel: [i for i in range(1, len(rel)) if abs(rel[i] - rel[i - 1]) > 10]  # noqa: E731
    assert max(abs(t) for t in turns["peg"]) <= 45 + 1e-6
    assert len(jumps(turns["peg"])) == 1 and len(jumps(turns[None])) == 2
    with pytest.raises(GtnInputError, match="symmetry_reference"):
        SkillSpec("attach", ("cap", "peg"), object_symmetries=(("cap", "square_z"),), symmetry_reference="cap")


def test_square_prism_frames_ignore_which_end_is_which():
    """All 8 orientations of a lying square prism (axis near +-y, any turn about it) and of a standing one
    give one frame; the lying one's canonical axis points to +y, the standing one's up."""
    from scipy.spatial.transform import Rotation

    from gtn_torch.geometry.symmetry import canonical_symmetric_pose, symmetry_rotations

    G = Rotation.from_matrix(symmetry_rotations("square_prism").numpy())
    assert len(G) == 8 and len(set(map(tuple, G.as_matrix().round(6).reshape(8, 9)))) == 8
    lying = Rotation.from_euler("z", 0.4) * Rotation.from_euler("x", -math.pi / 2 + 0.05)  # axis toward +y
    standing = Rotation.from_euler("xyz", [0.05, -0.03, 0.6])
    for r, axis in ((lying, 1), (standing, 2)):
        qs = torch.tensor((r * G).as_quat(scalar_first=True))
        c = canonical_symmetric_pose(torch.cat([torch.zeros(8, 3, dtype=torch.float64), qs], 1), "square_prism")
        assert torch.allclose(c, c[:1].expand_as(c), atol=1e-9)
        z = Rotation.from_quat(c[0, 3:].numpy(), scalar_first=True).apply([0.0, 0.0, 1.0])
        assert z[axis] > 0.9


def test_square_frames_of_a_lying_prism_turn_continuously_with_its_heading():
    """A lying prism turned about the vertical from -75 to 75 deg off +y: its canonical frame turns with
    it, in steps as small as the heading's, and keeps a horizontal local x (one frame per physical pose,
    with no 90 deg jump where the axis passes 45 deg)."""
    from scipy.spatial.transform import Rotation

    from gtn_torch.geometry.symmetry import canonical_symmetric_pose

    headings = torch.linspace(-1.3, 1.3, 105, dtype=torch.float64)  # 1.5 deg steps
    lying = [Rotation.from_euler("z", float(h)) * Rotation.from_euler("x", -math.pi / 2) for h in headings]
    for group in ("square_z", "square_prism"):
        qs = torch.tensor(Rotation.concatenate(lying).as_quat(scalar_first=True))
        c = canonical_symmetric_pose(torch.cat([torch.zeros(len(qs), 3, dtype=torch.float64), qs], 1), group)
        R = Rotation.from_quat(c[:, 3:].numpy(), scalar_first=True)
        steps = (R[1:] * R[:-1].inv()).magnitude()
        assert steps.max() < 0.03, (group, steps.max())
        assert abs(R.apply([1.0, 0.0, 0.0])[:, 2]).max() < 1e-9


class _Recording:
    """A recorded demo as SkillLibrary.fit reads it (skill, branch, times, states(), goal)."""

    def __init__(self, skill, branch, times, states):
        self.skill, self.branch, self.times, self._states, self.goal = skill, branch, times, states, None

    def states(self):
        return self._states


def _place_recordings(grasps, starts, target, n=40):
    """Carry a box (held at translation offset ``grasp`` from the hand, tool pointing down) so that the
    *box* ends at ``target``, then release: the hand's end differs with the grasp."""
    from gtn_torch.state import State

    q = torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=torch.float64)  # tool down
    fixture = torch.tensor([*target[:2], 0.0, 1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    recs = []
    for g, p0 in zip(grasps, starts):
        g = torch.as_tensor(g, dtype=torch.float64)
        p0 = torch.as_tensor(p0, dtype=torch.float64)
        from gtn_torch.geometry.quaternion import quat_apply

        ee_end = torch.as_tensor(target, dtype=torch.float64) - quat_apply(q, g)
        states = []
        for k in range(n):
            s = min(1.0, k / (n - 10))
            s = 3 * s**2 - 2 * s**3
            ee = torch.cat([p0 + s * (ee_end - p0), q])
            box = torch.cat([ee[:3] + quat_apply(q, g), q])
            grip = 1.0 if k < n - 5 else 0.0
            states.append(State(ee_pose=ee, gripper=grip, objects={"box": box, "fixture": fixture}))
        recs.append(_Recording("place", "default", [0.04 * k for k in range(n)], states))
    return recs


def test_held_object_is_modelled_as_the_carried_point(tmp_path, monkeypatch):
    """Demos that put a held box at one place with different grasps: the library models the box (carried
    point), so from a new grasp the retrieved hand puts the box there (a hand-pose model reproduces the
    demos' mean grasp and misses by the grasp difference); the choice survives save / load."""
    import gtn_torch.skills.library as library
    from gtn_torch.geometry.quaternion import quat_apply
    from gtn_torch.skills.spec import SkillSpec

    torch.set_num_threads(1)
    spec = SkillSpec("place", ("box", "fixture"), ("default",), 5)
    target = [0.40, 0.30, 0.08]
    recs = _place_recordings(
        [[0.0, 0.0, 0.03], [0.015, -0.01, 0.03], [-0.01, 0.015, 0.03]],
        [[0.55, 0.0, 0.30], [0.60, -0.05, 0.25], [0.50, 0.04, 0.28]],
        target,
    )
    new = _place_recordings([[0.025, 0.02, 0.03]], [[0.57, 0.03, 0.27]], target)[0].states()[0]
    g_new = torch.tensor([0.025, 0.02, 0.03], dtype=torch.float64)

    def box_error(lib):
        ref = lib.reference("place", "default", new)
        i = int(torch.nonzero(ref.gripper < 0.5)[0])  # the release
        box = ref.poses[i, :3] + quat_apply(ref.poses[i, 3:], g_new)
        return float((box - torch.tensor(target, dtype=torch.float64)).norm())

    lib = SkillLibrary.fit({"place": spec}, recs)
    assert lib.held_objects == {"place": "box"}
    assert library.frame_lever_arms(lib_demos := library.skill_demos_from_recordings(recs, spec)) == [
        library.START_FRAME_LEVER_ARM_RAD, library.START_FRAME_LEVER_ARM_RAD, 0.0
    ], lib_demos
    err = box_error(lib)
    monkeypatch.setattr(library, "MODEL_HELD_OBJECT", False)
    plain = SkillLibrary.fit({"place": spec}, recs)
    assert plain.held_objects == {"place": None}
    err_plain = box_error(plain)
    print('errors', err, err_plain)
    assert err < 0.004, (err, err_plain)
    assert err_plain > 0.01, (err, err_plain)  # the grasp differs by ~2.5 cm from the demos' mean
    lib.save(tmp_path)
    loaded = SkillLibrary.load(tmp_path)
    assert loaded.held_objects == {"place": "box"}
    assert torch.allclose(loaded.reference("place", "default", new).poses, lib.reference("place", "default", new).poses)


def test_further_goal_demos_need_a_new_goal_on_both_axes():
    """A second sort demo is recorded only towards a slot that differs from the first in x and in y."""
    from gtn_torch.backends.mujoco.demonstrator import GOAL_FRAME_MIN_SPREAD_M, _goal_positions, _new_goal_situation
    from gtn_torch.state import State

    app = make_application("bin_sorting")

    def goal_at(x, y):
        return State(torch.tensor([0.4, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0], dtype=torch.float64), 0.0,
                     {"box": torch.tensor([x, y, 0.075, 1.0, 0.0, 0.0, 0.0], dtype=torch.float64)})

    pair = ("sort", "default")
    seen = {pair: []}
    assert _new_goal_situation(app, pair, goal_at(0.45, 0.51), seen)
    seen[pair].append(_goal_positions(app, "sort", goal_at(0.45, 0.51)))
    d = GOAL_FRAME_MIN_SPREAD_M
    assert not _new_goal_situation(app, pair, goal_at(0.45, 0.51), seen)  # the same slot
    assert not _new_goal_situation(app, pair, goal_at(0.35, 0.51), seen)  # another row, same column
    assert not _new_goal_situation(app, pair, goal_at(0.45 - 2 * d, 0.51 - 0.5 * d), seen)
    assert _new_goal_situation(app, pair, goal_at(0.35, 0.42), seen)
    # skills without goal frames always record
    assert _new_goal_situation(app, ("scan", "default"), goal_at(0.45, 0.51), {("scan", "default"): seen[pair]})


def test_release_ramp_turns_the_carried_point_back_into_the_hand():
    """carried_point_demo: v_t = ee_t * g_t with g_t the grasp until the release, then scaled to the identity
    over RELEASE_RAMP_STEPS from RELEASE_RAMP_DELAY_STEPS after it (positions linearly, rotations by the same
    fraction of their rotation vector); checked against scipy, and ee_t is recovered exactly from v_t (as
    SkillLibrary.retrieve does)."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    import gtn_torch.skills.library as library
    from gtn_torch.skills.demos import SkillDemo
    from gtn_torch.skills.spec import SkillSpec

    spec = SkillSpec("flip", ("box", "station"), ("default",), 5)
    T, rel, n, delay = 30, 8, library.RELEASE_RAMP_STEPS, library.RELEASE_RAMP_DELAY_STEPS
    rng = np.random.default_rng(0)
    R_ee = Rotation.from_rotvec(rng.normal(0, 0.5, (T, 3)))
    p_ee = rng.normal(0, 0.2, (T, 3))
    R_g, p_g = Rotation.from_rotvec([0.1, -0.2, 0.3]), np.array([0.01, -0.02, 0.03])
    grip = np.where(np.arange(T) < rel, 1.0, 0.0)
    grip[25:] = 1.0  # a regrasp: the offset stays the identity
    obs = torch.tensor(np.c_[p_ee, R_ee.as_quat(scalar_first=True), grip])
    box0 = np.r_[p_ee[0] + R_ee[0].apply(p_g), (R_ee[0] * R_g).as_quat(scalar_first=True)]
    frames = torch.tensor(np.stack([obs[0, :7].numpy(), box0, [0.5, 0.2, 0.1, 1, 0, 0, 0]]))
    demo = SkillDemo(observations=obs, frames=frames, branch="default", dt=0.04)
    v = library.carried_point_demo(demo, spec, "box").observations
    w = np.clip(1 - (np.arange(T) - rel - delay) / n, 0, 1)
    for t in range(T):
        Rg = Rotation.from_rotvec(w[t] * R_g.as_rotvec())
        p = p_ee[t] + R_ee[t].apply(w[t] * p_g)
        q = (R_ee[t] * Rg).as_quat(scalar_first=True)
        assert np.allclose(v[t, :3].numpy(), p, atol=1e-9), t
        assert abs(abs(float(v[t, 3:7].numpy() @ q)) - 1) < 1e-9
    g = library.grasp_offset(frames, spec, "box")
    gt = library.ramped_offsets(g, library.release_ramp(v[:, 7]))
    back = library.compose_poses(v[:, :7], library.inverse_pose(gt))
    assert torch.allclose(back[:, :3], obs[:, :3], atol=1e-9)
    assert torch.allclose((back[:, 3:] * obs[:, 3:7]).sum(-1).abs(), torch.ones(T, dtype=torch.float64), atol=1e-9)


def test_carry_rotation_is_decided_in_the_frames():
    """carry_rotation_of: a box turned into one orientation in a (differently turned) fixture frame -> True;
    a box carried without turning the hand (released at the start's relative orientation) -> False."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    import gtn_torch.skills.library as library
    from gtn_torch.skills.demos import SkillDemo
    from gtn_torch.skills.spec import SkillSpec

    spec = SkillSpec("place", ("box", "fixture"), ("default",), 5)

    def demo(yaw0, fixture_yaw, turn_to_fixture):
        R0 = Rotation.from_euler("xz", [np.pi, yaw0])  # tool down, some yaw
        Rf = Rotation.from_euler("z", fixture_yaw)
        R1 = Rf * Rotation.from_euler("x", np.pi) if turn_to_fixture else R0
        T = 20
        Rs = Rotation.concatenate([R0] * 10 + [R1] * 10)
        obs = np.c_[np.linspace([0.5, 0, 0.3], [0.3, 0.3, 0.1], T), Rs.as_quat(scalar_first=True),
                    np.r_[np.ones(15), np.zeros(5)]]
        box0 = np.r_[obs[0, :3] - [0, 0, 0.03], R0.as_quat(scalar_first=True)]
        fix = np.r_[[0.3, 0.3, 0.0], Rf.as_quat(scalar_first=True)]
        return SkillDemo(observations=torch.tensor(obs), frames=torch.tensor(np.stack([obs[0, :7], box0, fix])),
                         branch="default", dt=0.04)

    sort = [demo(0.3, 0.0, True), demo(-0.4, 0.5, True)]
    assert library.carry_rotation_of(sort, spec, "box")
    drop = [demo(0.3, 0.0, False), demo(0.35, 0.5, False)]  # released alike in the world by chance
    assert not library.carry_rotation_of(drop, spec, "box")


def test_further_demos_need_a_new_start_offset_to_the_fixture():
    """A second pick_bin demo is recorded only where the box sits >= START_OFFSET_MIN_SPREAD_M (horizontal,
    Euclidean) elsewhere relative to the bin than in the first; after START_OFFSET_MAX_REJECTS turned-down
    occasions the next is taken anyway (a corner branch never starves); skills of one object always record."""
    from types import SimpleNamespace

    from gtn_torch.backends.mujoco.demonstrator import (
        START_OFFSET_MAX_REJECTS,
        START_OFFSET_MIN_SPREAD_M,
        _StartSituations,
    )
    from gtn_torch.state import State

    app = SimpleNamespace(skills={"pick_bin": SimpleNamespace(objects=("box", "source_bin")),
                                  "press": SimpleNamespace(objects=("button",))})

    def state(box_xy, bin_xy=(0.5, 0.0)):
        pose = lambda xy, z: torch.tensor([*xy, z, 1.0, 0.0, 0.0, 0.0], dtype=torch.float64)  # noqa: E731
        return State(torch.tensor([0.4, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0], dtype=torch.float64), 0.0,
                     {"box": pose(box_xy, 0.05), "source_bin": pose(bin_xy, 0.0), "button": pose((0.3, 0.3), 0.0)})

    pair, d = ("pick_bin", "centre"), START_OFFSET_MIN_SPREAD_M
    starts = _StartSituations()
    assert starts.new(app, pair, state((0.50, 0.00)))  # the first demo: always
    starts.add(app, pair, state((0.50, 0.00)))
    assert not starts.new(app, pair, state((0.506, 0.0)))  # 6 mm apart in the bin (cause of a 4.4 cm miss)
    assert not starts.new(app, pair, state((0.70, 0.0), bin_xy=(0.7 + 0.5 * d, 0.0)))  # elsewhere, same offset
    assert not starts.new(app, pair, state((0.5 + 0.6 * d, 0.6 * d)))  # 0.85 d apart (each axis 0.6 d)
    assert starts.new(app, pair, state((0.5 + 0.75 * d, 0.75 * d)))  # 1.06 d apart: Euclidean, not per axis
    assert starts.new(app, ("pick_bin", "wall_yp"), state((0.5, 0.0)))  # pairs are separate
    assert starts.new(app, ("press", "default"), state((0.5, 0.0)))  # one object: nothing to tell apart
    starts.add(app, ("press", "default"), state((0.5, 0.0)))
    assert starts.new(app, ("press", "default"), state((0.5, 0.0)))
    # the way out: after START_OFFSET_MAX_REJECTS turned down, the next is taken; a demo resets the count
    for _ in range(START_OFFSET_MAX_REJECTS - 3):
        assert not starts.new(app, pair, state((0.5, 0.0)))
    assert starts.new(app, pair, state((0.5, 0.0)))
    starts.add(app, pair, state((0.5, 0.0)))
    assert not starts.new(app, pair, state((0.5, 0.0)))


def test_further_demos_need_facts_not_yet_demonstrated():
    """A further demo of a pair is recorded only from facts none of its demos started from (a standing cap
    bound for the pallet after one bound for the peg); FACTS_WAIT_INSTANCES instances after the pair's last
    demo the next occasion is taken anyway (a pair met under one set of facts never starves); pairs are
    separate."""
    from gtn_torch.backends.mujoco.demonstrator import FACTS_WAIT_INSTANCES, _FactSituations
    from gtn_torch.state import State

    def state(ok, orientation="standing"):
        return State(torch.tensor([0.4, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0], dtype=torch.float64), 0.0, {},
                     {"inspection_ok": ok, "cap_orientation": orientation})

    standing, boundary = ("pick", "standing"), ("pick", "boundary")
    facts = _FactSituations()
    assert facts.new(standing, state(True), 0)  # the first demo: always
    facts.add(standing, state(True), 0)
    assert not facts.new(standing, state(True), 1)  # bound for the peg again
    assert facts.new(standing, state(False), 1)  # bound for the pallet: new
    assert facts.new(standing, state(True, "lying"), 1)  # another orientation is another set
    assert facts.new(boundary, state(True), 1)  # pairs are separate
    facts.add(standing, state(False), 3)
    # both sets shown: the next is taken once FACTS_WAIT_INSTANCES instances passed since the last demo
    assert not facts.new(standing, state(False), 3 + FACTS_WAIT_INSTANCES - 1)
    assert facts.new(standing, state(True), 3 + FACTS_WAIT_INSTANCES)


def test_limit_speed_retimes_only_what_is_too_fast():
    """A reference within the limits is returned as it is; one with a jump keeps its poses and gripper and
    gets times under which no segment (brute force, numpy) is faster than the limits."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from gtn_torch.skills.library import limit_speed
    from gtn_torch.trajectory import ReferenceTrajectory

    t = torch.linspace(0.0, 2.0, 51, dtype=torch.float64)
    pos = torch.stack([0.1 * t, torch.zeros_like(t), 0.3 + 0.0 * t], 1)
    quat = torch.tensor(Rotation.from_euler("z", 0.2 * t.numpy()[:, None]).as_quat(scalar_first=True))
    slow = ReferenceTrajectory(t, torch.cat([pos, quat], 1), torch.zeros(51, dtype=torch.float64))
    assert limit_speed(slow, 0.5, 1.0) is slow
    jump = pos.clone()
    jump[25:, 2] -= 0.15  # 15 cm in one 40 ms step: 3.75 m/s
    fast = ReferenceTrajectory(t, torch.cat([jump, quat], 1), slow.gripper)
    out = limit_speed(fast, 0.5, 1.0)
    assert torch.equal(out.poses, fast.poses) and torch.equal(out.gripper, fast.gripper)
    dt = np.diff(out.times.numpy())
    assert (dt > 0).all()
    speed = np.linalg.norm(np.diff(jump.numpy(), axis=0), axis=1) / dt
    assert speed.max() <= 0.5 + 1e-9 and out.times[-1] > t[-1] + 0.25


def test_demo_peak_speeds_match_finite_differences():
    import numpy as np
    from scipy.spatial.transform import Rotation

    from gtn_torch.skills.demos import SkillDemo
    from gtn_torch.skills.library import demo_peak_speeds

    rng = np.random.default_rng(0)
    p = np.cumsum(rng.normal(0, 0.01, (30, 3)), 0)
    r = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.02, (30, 3)), 0))
    obs = torch.tensor(np.concatenate([p, r.as_quat(scalar_first=True), np.zeros((30, 1))], 1))
    frames = torch.tensor([[0.0, 0, 0, 1, 0, 0, 0]] * 2, dtype=torch.float64)
    demo = SkillDemo(observations=obs, frames=frames, branch="default", dt=0.04)
    v, w = demo_peak_speeds([demo])
    assert v == pytest.approx((np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.04).max())
    steps = (r[1:] * r[:-1].inv()).magnitude()
    assert w == pytest.approx((steps / 0.04).max(), rel=1e-6)


def test_a_lying_cap_is_dropped_into_the_pallet_either_end_first():
    """``drop/from_top`` learned from demos that all held the cap's opening to one side of the hand drops a
    cap held the other way round into the pallet too: the pallet takes a lying cap either end first, so the
    skill's frames treat both ends alike (with the cap's end told apart, the hand's turn relative to the cap
    was the rule and the hand was turned over)."""
    from gtn_torch.backends.mujoco.apps.assembly.perception import opening_side

    torch.set_num_threads(1)
    app = make_application("assembly")
    pair = ("drop", "from_top")
    demos = generate_demonstrations(app, seed=2, demos_per_branch=2, only=[pair], progress=False)
    sides = {opening_side(d.states()[0]) for d in demos}
    assert len(demos) == 2 and len(sides) == 1  # the case in question: every demo the same way round
    spec = dataclasses.replace(app.skills["drop"], branches=("from_top",))
    lib = SkillLibrary.fit({"drop": spec}, demos)
    backend = app.make_backend()
    for seed in range(5000, 5100):
        inst = app.sample_instance(seed)
        if app.expert_decision(inst.initial, inst.goal) != ("pick", "lying"):
            continue
        start = backend.reset(inst)
        held = backend.execute(app.expert_reference("pick", "lying", start, inst.goal)).final_state
        if app.expert_decision(held, inst.goal) == pair and opening_side(held) not in sides:
            break
    else:
        raise AssertionError("no problem holds the cap the other way round")
    out = backend.execute(lib.reference(*pair, held, inst.goal))
    assert app.skill_effect_reached(*pair, held, out.final_state, inst.goal), seed
