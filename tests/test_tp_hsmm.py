"""TP-HSMM with branches: segment posterior vs brute force, EM monotonicity, invariance, products, errors."""

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry import Frames, euclidean, pose_compose, quat_angle, robot_pose_manifold
from gtn_torch.skills.demos import SkillDemo, demo_from_states, validate_demos
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.skills.synthetic import make_reaching_dataset
from gtn_torch.skills.tp_hsmm import TPHSMM, segment_posterior
from gtn_torch.state import State

f64 = torch.float64


@pytest.fixture(scope="module")
def reach():
    ds = make_reaching_dataset(n_demos=6, branches=("top", "side"), seed=0, n_test=4)
    return ds, TPHSMM.fit(ds.demos, ds.spec)


def euclid_demos(n=4, K_len=40, seed=0, branch="a"):
    """2-D trajectories defined in frame 0 of two random affine frames."""
    rng = np.random.default_rng(seed)
    demos = []
    for i in range(n):
        A = torch.tensor(rng.normal(size=(2, 2, 2))) + 2 * torch.eye(2, dtype=f64)
        b = torch.tensor(rng.normal(size=(2, 2)))
        T = K_len + 3 * i
        s = torch.linspace(0, 1, T, dtype=f64)[:, None]
        loc = torch.cat([torch.sin(3 * s), s**2], 1) + 0.05 * torch.tensor(rng.normal(size=(T, 2)))
        demos.append(SkillDemo(loc @ A[0].T + b[0], Frames(A, b), branch))
    return demos


# ------------------------------------------------------------------------------------ segment posterior
def test_segment_posterior_matches_brute_force_enumeration():
    torch.manual_seed(0)
    K, T = 3, 7
    logb = torch.randn(2, T, K, dtype=f64) * 2
    lengths = torch.tensor([7, 5])
    gamma, logZ = segment_posterior(logb, lengths)
    for n in range(2):
        Tn = int(lengths[n])
        total, g = [], torch.zeros(Tn, K, dtype=f64)
        segs = []
        for cuts in itertools.combinations(range(1, Tn), K - 1):
            bounds = (0, *cuts, Tn)
            lab = torch.cat([torch.full((bounds[k + 1] - bounds[k],), k) for k in range(K)])
            segs.append(lab)
            total.append(logb[n, torch.arange(Tn), lab].sum())
        total = torch.stack(total)
        Z = torch.logsumexp(total, 0)
        assert torch.allclose(logZ[n], Z, atol=1e-12)
        w = torch.exp(total - Z)
        for lab, wi in zip(segs, w):
            g[torch.arange(Tn), lab] += wi
        assert torch.allclose(gamma[n, :Tn], g, atol=1e-12)


# ------------------------------------------------------------------------------------------------- EM
def test_em_loglik_never_decreases_euclidean_without_regularisation():
    demos = euclid_demos()
    spec = SkillSpec("e", ("o",), ("a",), 4)
    m = TPHSMM.fit(demos, spec, euclidean(2), reg=0.0, shrinkage=0.0, max_iter=40, tol=0.0)
    ll = np.array(m.fit_info["loglik"])
    assert len(ll) == 41
    assert (np.diff(ll) >= -1e-9 * np.abs(ll[:-1])).all()
    assert ll[-1] > ll[0] + 1.0  # EM did something


def test_durations_sum_to_demo_lengths_and_structure(reach):
    ds, m = reach
    K = m.n_components
    for b, name in enumerate(ds.spec.branches):
        lengths = [d.n_steps for d in ds.demos if d.branch == name]
        # expected segment lengths of a demo add up to its length exactly
        assert m.duration_mean(name).sum().item() == pytest.approx(np.mean(lengths), abs=1e-6)
        assert (m.duration_std(name) >= 1.0).all()
        assert m.log_init(name).tolist() == [0.0] + [-math.inf] * (K - 1)
        trans = m.log_trans(b)
        assert torch.equal(torch.isfinite(trans), torch.diag(torch.ones(K - 1, dtype=torch.bool), 1))
        pmf = m.log_duration_pmf(name, 120)
        assert pmf.shape == (K, 120)
        assert torch.allclose(torch.logsumexp(pmf, -1), torch.zeros(K, dtype=f64), atol=1e-12)


def test_reproduction_generalises_to_held_out_frames(reach):
    ds, m = reach
    for f, b, gt in zip(ds.test_frames, ds.test_branches, ds.test_trajectories):
        mu, S = m.world_gaussians(f, b)
        assert mu.shape == (6, 8) and S.shape == (6, 7, 7)
        # the final component is the grasp: position and orientation fixed in the object frame
        assert (mu[-1, :3] - gt[-1, :3]).norm() < 0.03
        assert quat_angle(mu[-1, 3:7], gt[-1, 3:7]) < 0.1
        assert mu[-1, 7] > 0.8 and mu[0, 7] < 0.2
        assert torch.allclose(mu[:, 3:7].norm(dim=-1), torch.ones(6, dtype=f64))
        assert (torch.linalg.eigvalsh(S) > 0).all()


def test_invariance_to_a_common_rigid_transform(reach):
    ds, m = reach
    G = torch.tensor(
        [0.3, -0.2, 0.5, *torch.nn.functional.normalize(torch.tensor([0.3, 0.5, -0.2, 0.7]), dim=0)],
        dtype=f64,
    )

    def move(x):  # (..., 8) robot vector or (..., 7) pose
        return torch.cat([pose_compose(G.expand(x.shape[:-1] + (7,)), x[..., :7]), x[..., 7:]], -1)

    moved = [SkillDemo(move(d.observations), move(d.frames), d.branch, d.dt) for d in ds.demos]
    m2 = TPHSMM.fit(moved, ds.spec)
    R = torch.tensor(
        __import__("scipy.spatial.transform", fromlist=["Rotation"])
        .Rotation.from_quat(G[3:].numpy(), scalar_first=True)
        .as_matrix()
    )
    for f, b in zip(ds.test_frames, ds.test_branches):
        mu, S = m.world_gaussians(f, b)
        mu2, S2 = m2.world_gaussians(move(f), b)
        exp_mu = move(mu)
        assert torch.allclose(mu2[:, :3], exp_mu[:, :3], atol=1e-6)
        sign = torch.sign((mu2[:, 3:7] * exp_mu[:, 3:7]).sum(-1, keepdim=True))
        assert torch.allclose(mu2[:, 3:7], sign * exp_mu[:, 3:7], atol=1e-6)
        assert torch.allclose(mu2[:, 7], mu[:, 7], atol=1e-6)
        exp_S = S.clone()
        exp_S[:, :3, :] = R @ S[:, :3, :]
        exp_S[:, :, :3] = exp_S[:, :, :3] @ R.T
        assert torch.allclose(S2, exp_S, atol=1e-6, rtol=1e-6)
    assert m2.dur_mean.sub(m.dur_mean).abs().max() < 1e-4  # steps; EM amplifies rounding slightly


def test_euclidean_product_equals_closed_form():
    demos = euclid_demos()
    spec = SkillSpec("e", ("o",), ("a",), 4)
    m = TPHSMM.fit(demos, spec, euclidean(2))
    A = torch.tensor([[[1.5, 0.2], [-0.3, 0.8]], [[0.0, -1.0], [1.0, 0.0]]], dtype=f64)
    b = torch.tensor([[0.5, -1.0], [2.0, 0.3]], dtype=f64)
    mu, S = m.world_gaussians(Frames(A, b), "a")
    for k in range(4):
        lam, eta = np.zeros((2, 2)), np.zeros(2)
        for p in range(2):
            Ap, bp = A[p].numpy(), b[p].numpy()
            mp = Ap @ m.mu[0, k, p].numpy() + bp
            Sp = Ap @ m.Sigma[0, k, p].numpy() @ Ap.T
            lam += np.linalg.inv(Sp)
            eta += np.linalg.inv(Sp) @ mp
        S_ref = np.linalg.inv(lam)
        assert np.allclose(S[k].numpy(), S_ref, atol=1e-12)
        assert np.allclose(mu[k].numpy(), S_ref @ eta, atol=1e-12)


def test_manifold_product_is_stationary_and_exact_for_agreeing_frames(reach):
    ds, m = reach
    # Stationarity: at the product mean the information-weighted tangent means cancel.
    f = Frames.from_poses(ds.test_frames[0], m.manifold)
    mu, S = m.world_gaussians(f, 0)
    mu_w, S_w = f.local_to_world(m.mu[0].transpose(0, 1), m.Sigma[0].transpose(0, 1))
    u, J = m.manifold.log_with_jacobian(mu[None], mu_w)
    Lp = torch.linalg.inv(J @ S_w @ J.transpose(-1, -2))
    assert (Lp @ u[..., None]).sum(0).abs().max() < 1e-8
    assert torch.allclose(torch.linalg.inv(Lp.sum(0)), S, atol=1e-12)
    # Two frames with identical Gaussians in the world: the product keeps the mean and halves Sigma.
    one = TPHSMM(
        SkillSpec("s", ("o",), ("a",), 1),
        m.manifold,
        m.mu[:1, :1, :1].expand(1, 1, 2, 8).clone(),
        m.Sigma[:1, :1, :1].expand(1, 1, 2, 7, 7).clone(),
        torch.ones(1, 1, dtype=f64),
        torch.ones(1, 1, dtype=f64),
        torch.ones(1, dtype=torch.long),
        m.reg,
        0.01,
    )
    pose = ds.test_frames[0][0]
    mu1, S1 = one.world_gaussians(torch.stack([pose, pose]), "a")
    ref_mu, ref_S = f.local_to_world(m.mu[0, 0, :1][None], m.Sigma[0, 0, :1][None])
    assert torch.allclose(mu1[0, :3], ref_mu[0, 0, :3], atol=1e-12)
    assert quat_angle(mu1[0, 3:7], ref_mu[0, 0, 3:7]) < 1e-9
    assert torch.allclose(S1[0], ref_S[0, 0] / 2, atol=1e-12)


def test_emissions_match_scipy(reach):
    ds, m = reach
    f, x = ds.test_frames[1], ds.test_trajectories[1][::40]
    le = m.log_emission(f, "side", x)
    mu, S = m.world_gaussians(f, "side")
    for k in range(6):
        u = m.manifold.log(mu[k], x)
        assert np.allclose(le[:, k].numpy(), multivariate_normal(np.zeros(7), S[k].numpy()).logpdf(u.numpy()))
    lf = m.log_emission(f, "side", x, per_frame=True)
    F = Frames.from_poses(f, m.manifold)
    xl = F.world_to_local(x)
    b = ds.spec.branch_index("side")
    ref = sum(
        multivariate_normal(np.zeros(7), m.Sigma[b, 2, p].numpy()).logpdf(
            m.manifold.log(m.mu[b, 2, p], xl[p]).numpy()
        )
        for p in range(2)
    )
    assert np.allclose(lf[:, 2].numpy(), ref)
    start = m.branch_start_loglik(f, x[0])
    for b in range(2):
        ref = sum(
            multivariate_normal(np.zeros(7), m.Sigma[b, 0, p].numpy()).logpdf(
                m.manifold.log(m.mu[b, 0, p], xl[p, 0]).numpy()
            )
            for p in range(2)
        )
        assert start[b].item() == pytest.approx(ref, rel=1e-10)


def test_degenerate_data_gives_no_nan():
    ds = make_reaching_dataset(n_demos=2, branches=("top",), seed=1, variation=0.0)
    d = ds.demos[0]
    same = [SkillDemo(d.observations.clone(), d.frames.clone(), "top") for _ in range(3)]
    for demos, reg in [(same, 1e-5), (same, 0.0)]:
        m = TPHSMM.fit(demos, ds.spec, reg=reg)
        mu, S = m.world_gaussians(ds.test_frames[0], "top")
        for t in [
            m.mu,
            m.Sigma,
            m.dur_mean,
            m.dur_std,
            mu,
            S,
            m.log_emission(ds.test_frames[0], 0, d.observations),
        ]:
            assert torch.isfinite(t).all()
    # a frame that never moves, a constant gripper, a standing-still demo
    still = d.observations[:1].expand(30, 8).clone()
    demos = [SkillDemo(still, d.frames, "top"), SkillDemo(d.observations, d.frames, "top")]
    m = TPHSMM.fit(demos, ds.spec)
    assert torch.isfinite(m.Sigma).all() and torch.isfinite(m.world_gaussians(d.frames, 0)[1]).all()


def test_single_frame_euclidean_high_dimension():
    rng = np.random.default_rng(3)
    D = 9
    demos = [
        SkillDemo(
            torch.tensor(rng.normal(size=(50, D))).cumsum(0),
            Frames(torch.eye(D, dtype=f64)[None], torch.zeros(1, D)),
            "a",
        )
        for _ in range(3)
    ]
    m = TPHSMM.fit(demos, SkillSpec("e", (), ("a",), 5), euclidean(D))
    mu, S = m.world_gaussians(Frames(torch.eye(D, dtype=f64)[None], torch.zeros(1, D)), 0)
    assert torch.allclose(mu, m.mu[0, :, 0]) and torch.allclose(S, m.Sigma[0, :, 0])


def test_bad_inputs_raise_clear_errors():
    ds = make_reaching_dataset(n_demos=4, seed=0)
    spec, demos = ds.spec, ds.demos
    with pytest.raises(GtnInputError, match=r"demos\[1\].observations: expected shape \(T, 8\)"):
        TPHSMM.fit([demos[0], SkillDemo(demos[1].observations[:, :7], demos[1].frames, "top")], spec)
    obs = demos[0].observations.clone()
    obs[3, 2] = float("nan")
    with pytest.raises(GtnInputError, match="non-finite"):
        SkillDemo(obs, demos[0].frames, "top")
    obs = demos[0].observations.clone()
    obs[5, 3:7] *= 1.5
    with pytest.raises(GtnInputError, match="unit norm"):
        TPHSMM.fit([SkillDemo(obs, demos[0].frames, "top"), demos[1]], spec)
    with pytest.raises(GtnInputError, match="unknown branch 'lateral'"):
        TPHSMM.fit([SkillDemo(demos[0].observations, demos[0].frames, "lateral")], spec)
    with pytest.raises(GtnInputError, match=r"at least 1 demonstration.*\['side'\]"):
        TPHSMM.fit([d for d in demos if d.branch == "top"], spec)
    with pytest.raises(GtnInputError, match="at least 6 steps"):
        TPHSMM.fit([SkillDemo(demos[0].observations[:4], demos[0].frames, "top"), demos[1]], spec)
    with pytest.raises(GtnInputError, match="has 2 frames"):
        TPHSMM.fit([SkillDemo(demos[0].observations, demos[0].frames[:1], "top"), demos[1]], spec)
    with pytest.raises(GtnInputError, match="reg"):
        TPHSMM.fit(demos, spec, reg=-1.0)
    with pytest.raises(GtnInputError, match="SkillDemo.frames"):
        SkillDemo(demos[0].observations, torch.zeros(2, 6), "top")
    m = TPHSMM.fit(demos, spec)
    with pytest.raises(GtnInputError, match="has 2 frames, got 3"):
        m.world_gaussians(torch.cat([ds.test_frames[0], ds.test_frames[0][:1]]), "top")
    with pytest.raises(GtnInputError, match="no branch"):
        m.world_gaussians(ds.test_frames[0], "nope")
    with pytest.raises(GtnInputError, match=r"expected shape \(8,\)"):
        m.branch_start_loglik(ds.test_frames[0], ds.test_trajectories[0][:3])


def test_demo_from_states_uses_initial_frames():
    spec = SkillSpec("pick", ("cap", "peg"), ("a",), 2)
    q = [1.0, 0.0, 0.0, 0.0]
    states = [
        State(
            ee_pose=[0.1 * i, 0, 0.3, *q],
            gripper=i / 4,
            objects={"cap": [0.5, 0, 0, *q], "peg": [0, 0.5 + i, 0, *q]},
        )
        for i in range(5)
    ]
    d = demo_from_states(states, spec, "a", dt=0.02)
    assert d.observations.shape == (5, 8) and torch.equal(d.observations[2], states[2].robot_vector())
    assert torch.equal(
        d.frames, torch.stack([states[0].ee_pose, states[0].objects["cap"], states[0].objects["peg"]])
    )
    obs, frames = validate_demos([d], spec, robot_pose_manifold())
    assert frames.n_frames == 3 and frames.batch_shape == (1,)
    with pytest.raises(GtnInputError, match="no object 'peg'"):
        demo_from_states([State(ee_pose=[0, 0, 0, *q], objects={"cap": [0, 0, 0, *q]})], spec, "a", 0.02)


# ------------------------------------------------------------------------------------------ stopping rule
def test_convergence_is_reported_honestly():
    import warnings

    demos = euclid_demos()
    spec = SkillSpec("e", ("o",), ("a",), 4)
    # plain ML EM: monotone, stops by the documented rule with converged True and a change below tol
    m = TPHSMM.fit(demos, spec, euclidean(2), shrinkage=0.0, max_iter=200, tol=1e-6)
    info = m.fit_info
    n_steps = sum(d.observations.shape[0] for d in demos)
    assert info["converged"] and info["stop_reason"] == "converged"
    assert abs(info["loglik"][-1] - info["loglik"][-2]) < 1e-6 * n_steps
    # the cap runs out: a warning and converged False
    with pytest.warns(RuntimeWarning, match="max_iter=2"):
        m = TPHSMM.fit(demos, spec, euclidean(2), shrinkage=0.0, max_iter=2, tol=0.0)
    assert not m.fit_info["converged"] and m.fit_info["stop_reason"] == "max_iter"
    # whatever the rule stopped on, converged is True only when the last change is below tol
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for shrink in (0.3, 0.5, 0.8):
            info = TPHSMM.fit(demos, spec, euclidean(2), shrinkage=shrink, max_iter=30).fit_info
            gain = info["loglik"][-1] - info["loglik"][-2]
            assert info["converged"] == (abs(gain) < 1e-6 * n_steps), (shrink, info["stop_reason"], gain)
            assert (info["stop_reason"] == "objective_decreased") == (gain < 0 and not info["converged"])


def test_shrinkage_never_mixes_the_units_of_a_euclidean_block():
    """[position, velocity] in one Euclidean block: the shrinkage target keeps each coordinate's own variance.

    Velocities 100x larger than positions: an isotropic block target would put ~velocity-sized variances on
    the positions (the 15 cm errors of the issue); per-coordinate targets give each coordinate's own variance."""
    g = torch.Generator().manual_seed(0)
    demos = []
    for i in range(3):
        T = 50 + i
        s = torch.linspace(0, 1, T, dtype=f64)[:, None]
        pos = torch.cat([s, s**2], 1) * 0.1 + 0.002 * torch.randn(T, 2, generator=g, dtype=f64)
        vel = torch.cat([torch.ones_like(s), 2 * s], 1) * 10.0 + 0.2 * torch.randn(T, 2, generator=g, dtype=f64)
        A, b = torch.eye(4, dtype=f64).expand(1, 4, 4), torch.zeros(1, 4, dtype=f64)
        demos.append(SkillDemo(torch.cat([pos, vel], 1), Frames(A, b), "a"))
    spec = SkillSpec("pv", (), ("a",), 3)
    m = TPHSMM.fit(demos, spec, euclidean(4), shrinkage=0.5)
    ml = TPHSMM.fit(demos, spec, euclidean(4), shrinkage=0.0)
    var, var_ml = m.Sigma.diagonal(dim1=-2, dim2=-1), ml.Sigma.diagonal(dim1=-2, dim2=-1)
    # the diagonal stays near the ML one (segmentations differ a little): shrinkage pulls the off-diagonal terms
    assert torch.allclose(var, var_ml, rtol=0.15)
    # an isotropic block target would have given the positions half the block's mean variance (> 0.5)
    assert var[..., :2].max() < 1e-3 and var[..., 2:].mean(-1).min() > 1.0
