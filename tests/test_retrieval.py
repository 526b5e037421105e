"""Skill retrieval (TP-HSMM -> Viterbi -> LQR) on the synthetic two-frame reaching data set."""

import pytest
import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.skills.retrieval import retrieve
from gtn_torch.skills.synthetic import make_reaching_dataset
from gtn_torch.skills.tp_hsmm import TPHSMM


@pytest.fixture(scope="module")
def reaching():
    torch.set_num_threads(1)
    ds = make_reaching_dataset(n_demos=8, n_test=6, T=100, components_per_branch=8, seed=3)
    return ds, TPHSMM.fit(ds.demos, ds.spec)


def test_held_out_reaches_follow_ground_truth(reaching):
    # Ground truth is the noise-free reach for new frame pairs (4 demos per branch). The demos' own
    # variation is ~1 cm at the pre-grasp and ~2 mm at the grasp; the LQR rounds the pre-grasp corner.
    # Bars: grasp (end point) within 1 cm, mean distance of the true path to the retrieved one < 3 cm,
    # final orientation within 6 deg, gripper closed at the end (measured: <= 3.2 mm, 16 mm mean).
    ds, model = reaching
    for frames, branch, gt in zip(ds.test_frames, ds.test_branches, ds.test_trajectories):
        r = retrieve(model, branch, frames, gt[0])
        obs = r.observations
        path = torch.cdist(gt[:, :3], obs[:, :3]).min(1).values
        assert path.mean() < 0.03, (branch, path.mean())
        assert (obs[-1, :3] - gt[-1, :3]).norm() < 0.01, branch
        cos = (obs[-1, 3:7] * gt[-1, 3:7]).sum().abs().clamp(max=1.0)
        assert 2 * torch.acos(cos) < 0.105, branch
        assert obs[-1, 7] == 1.0 and obs[0, 7] == 0.0


def test_retrieval_shapes_and_start(reaching):
    ds, model = reaching
    f, b, gt = ds.test_frames[0], ds.test_branches[0], ds.test_trajectories[0]
    r = retrieve(model, b, f, gt[0], n_steps=50)
    K = model.n_components
    assert r.observations.shape == (50, 8)
    assert r.reference.poses.shape == (50, 7) and r.reference.gripper.shape == (50,)
    assert r.components.shape == (50,) and r.mu.shape == (K, 8) and r.Sigma.shape == (K, 7, 7)
    # left-to-right: components never decrease, start at 0, end at K-1
    assert (r.components[1:] >= r.components[:-1]).all() and r.components[0] == 0 and r.components[-1] == K - 1
    # the reference starts at the start state (LQR x0 = 0 in the tangent space at the start)
    assert torch.allclose(r.observations[0, :7], gt[0, :7], atol=1e-9)
    assert torch.allclose(r.reference.times[1] - r.reference.times[0], torch.tensor(model.dt_s, dtype=torch.float64))
    # crisp gripper: only 0 or 1, switching once; the smooth variant is in between somewhere
    g = r.reference.gripper
    assert set(g.unique().tolist()) <= {0.0, 1.0} and int((g[1:] != g[:-1]).sum()) == 1
    smooth = retrieve(model, b, f, gt[0], n_steps=50, crisp_gripper=False).reference.gripper
    assert ((smooth > 0.05) & (smooth < 0.95)).any()


def test_retrieval_errors(reaching):
    ds, model = reaching
    f, b, gt = ds.test_frames[0], ds.test_branches[0], ds.test_trajectories[0]
    with pytest.raises(GtnInputError, match="start"):
        retrieve(model, b, f, gt[0, :7])
    with pytest.raises(GtnInputError, match="n_steps"):
        retrieve(model, b, f, gt[0], n_steps=model.n_components - 1)
    with pytest.raises(GtnInputError, match="branch"):
        retrieve(model, "nope", f, gt[0])
    with pytest.raises(GtnInputError, match="frames"):
        retrieve(model, b, f[:1], gt[0])


def test_goal_conditions_the_retrieval(reaching):
    """A goal 30 cm from where the skill would end moves the end there (it used to give identical output)."""
    ds, model = reaching
    f, b, gt = ds.test_frames[0], ds.test_branches[0], ds.test_trajectories[0]
    free = retrieve(model, b, f, gt[0]).observations
    goal = free[-1].clone()
    goal[:3] += torch.tensor([0.3, 0.0, 0.0], dtype=torch.float64)
    obs = retrieve(model, b, f, gt[0], goal=goal).observations
    assert (obs[-1, :3] - goal[:3]).norm() < 0.01
    assert (free[-1, :3] - goal[:3]).norm() > 0.29
    assert torch.allclose(obs[0, :7], gt[0, :7], atol=1e-9)  # still from the start
    # a goal where the skill ends anyway changes the end by little
    near = retrieve(model, b, f, gt[0], goal=free[-1]).observations
    assert (near[-1, :3] - free[-1, :3]).norm() < 1e-3
    with pytest.raises(GtnInputError, match="goal_std"):
        retrieve(model, b, f, gt[0], goal=goal, goal_std=0.0)


def test_retrieval_on_a_euclidean_manifold_has_no_robot_reference():
    from gtn_torch.geometry import Frames, euclidean
    from gtn_torch.skills.demos import SkillDemo
    from gtn_torch.skills.spec import SkillSpec

    g = torch.Generator().manual_seed(0)
    demos = []
    for i in range(3):  # a 2-D curve in frame 0, the frames shifted per demo
        b = 0.3 * torch.randn(2, 2, generator=g, dtype=torch.float64)
        s = torch.linspace(0, 1, 40 + 3 * i, dtype=torch.float64)[:, None]
        noise = 0.01 * torch.randn(s.shape[0], 2, generator=g, dtype=torch.float64)
        loc = torch.cat([torch.sin(3 * s), s**2], 1) + noise
        demos.append(SkillDemo(loc + b[0], Frames(torch.eye(2, dtype=torch.float64).expand(2, 2, 2), b), "a"))
    m = TPHSMM.fit(demos, SkillSpec("e", ("o",), ("a",), 4), euclidean(2))
    r = retrieve(m, "a", demos[0].frames, demos[0].observations[0], n_steps=40)
    assert r.reference is None and r.observations.shape == (40, 2)
    # it follows the demo it was learned from (same frames): mean distance well under the demo's extent
    assert torch.cdist(demos[0].observations, r.observations).min(1).values.mean() < 0.1
