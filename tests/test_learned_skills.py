"""Skills learned from a few scripted demonstrations, executed physically in MuJoCo."""

import collections
import dataclasses

import pytest
import torch

from gtn_torch.backends.application import TaskFailedError
from gtn_torch.backends.mujoco.apps import make_application
from gtn_torch.backends.mujoco.demonstrator import generate_demonstrations
from gtn_torch.skills.library import SkillLibrary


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


def _run_tasks(app, lib, seeds):
    backend = app.make_backend()
    ok, total, solved = collections.Counter(), collections.Counter(), 0
    for seed in seeds:
        inst = app.sample_instance(seed)
        state = backend.reset(inst)
        for _ in range(12):
            try:
                d = app.expert_decision(state, inst.goal)
            except TaskFailedError:  # a learned skill left the scene unrecoverable
                break
            if d is None:
                break
            out = backend.execute(lib.reference(*d, state, inst.goal))
            good = app.skill_effect_reached(*d, state, out.final_state)
            total[d] += 1
            ok[d] += good
            state = out.final_state
            if not good:
                break
        solved += app.is_solved(state, inst.goal)
    return ok, total, solved


@pytest.mark.slow
@pytest.mark.parametrize("name", ["bin_sorting", "assembly"])
def test_learned_skills_reach_their_effects(name):
    """The expert's decisions with learned skills (2 demos per branch): >= 95 % effects, >= 90 % tasks."""
    torch.set_num_threads(1)
    app = make_application(name)
    lib = SkillLibrary.fit(app.skills, generate_demonstrations(app, seed=0))
    ok, total, solved = _run_tasks(app, lib, range(1000, 1040))
    rates = {k: ok[k] / total[k] for k in total}
    assert all(r >= 0.95 for r in rates.values()), rates
    assert solved >= 0.9 * 40, solved


def test_symmetric_frames_are_canonical():
    """All 24 recorded orientations of one cube pose (and 4 of a square cap) give one frame."""
    from scipy.spatial.transform import Rotation

    from gtn_torch.skills.library import _symmetry_rotations, canonical_symmetric_pose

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
