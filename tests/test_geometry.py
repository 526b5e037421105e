"""Geometry: quaternions vs scipy, log/exp edge cases, Karcher mean, poses vs 4x4 matrices,
manifolds, frames.
"""

import math

import numpy as np
import pytest
import torch
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry import (
    Euclidean,
    Frames,
    Manifold,
    Quaternion,
    euclidean,
    matrix_to_quat,
    pose_apply,
    pose_compose,
    pose_inverse,
    pose_to_matrix,
    quat_angle,
    quat_apply,
    quat_canonical,
    quat_conjugate,
    quat_exp,
    quat_exp_map,
    quat_inverse,
    quat_karcher_mean,
    quat_log,
    quat_log_map,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
    relative_pose,
    robot_pose_manifold,
    so3_right_jacobian,
    so3_right_jacobian_inv,
    validate_pose,
)

f64 = torch.float64


def rand_quat(n, seed=0):
    return torch.tensor(Rotation.random(n, random_state=seed).as_quat(scalar_first=True), dtype=f64)


def to_rot(q):
    return Rotation.from_quat(q.numpy(), scalar_first=True)


def rand_pose(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.cat([torch.randn(n, 3, generator=g, dtype=f64), rand_quat(n, seed)], -1)


def same_rotation(a, b, atol=1e-10):
    """Equal up to the sign of the quaternion."""
    d = torch.minimum((a - b).abs().amax(-1), (a + b).abs().amax(-1))
    return bool((d < atol).all())


# ------------------------------------------------------------------------------------------ quaternions
def test_multiply_matrix_and_inverse_match_scipy():
    a, b = rand_quat(20, 1), rand_quat(20, 2)
    ab = quat_multiply(a, b)
    ref = (to_rot(a) * to_rot(b)).as_quat(scalar_first=True)
    assert same_rotation(ab, torch.tensor(ref))
    assert torch.allclose(quat_to_matrix(a), torch.tensor(to_rot(a).as_matrix()), atol=1e-12)
    assert same_rotation(matrix_to_quat(quat_to_matrix(a)), a)
    assert (matrix_to_quat(quat_to_matrix(a))[:, 0] >= 0).all()
    assert same_rotation(
        quat_multiply(a, quat_inverse(a)), torch.tensor([1.0, 0, 0, 0], dtype=f64).expand(20, 4)
    )
    assert torch.allclose(quat_inverse(2.0 * a), quat_conjugate(a) / 2.0)
    assert (quat_canonical(-a)[:, 0] >= 0).all() and same_rotation(quat_canonical(-a), a)


def test_pure_torch_conversions_match_scipy_on_every_branch():
    """matrix_to_quat picks one of four candidates (largest of w, x, y, z); rotations near 180 degrees about
    each axis exercise every one. quat_apply broadcasts like quat_multiply."""
    axes = torch.eye(3, dtype=f64)
    near_pi = torch.cat([axes * (math.pi - 1e-3), (axes + 0.01) * 3.1, torch.zeros(1, 3, dtype=f64)])
    rv = torch.cat([torch.from_numpy(Rotation.random(200, random_state=5).as_rotvec()), near_pi])
    q = torch.from_numpy(Rotation.from_rotvec(rv.numpy()).as_quat(scalar_first=True))
    Rm = torch.from_numpy(Rotation.from_rotvec(rv.numpy()).as_matrix())
    picked = torch.stack([q[:, 0].abs(), *q[:, 1:].abs().unbind(-1)], -1).argmax(-1)
    assert set(picked.tolist()) == {0, 1, 2, 3}
    torch.testing.assert_close(quat_to_matrix(q), Rm, atol=1e-14, rtol=0)
    torch.testing.assert_close(quat_to_matrix(3.0 * q), Rm, atol=1e-14, rtol=0)  # scale invariant
    got = matrix_to_quat(Rm)
    assert (got[:, 0] >= 0).all() and same_rotation(got, q, atol=1e-13)
    v = torch.randn(7, 1, 3, dtype=f64, generator=torch.Generator().manual_seed(0))
    ref = Rotation.from_quat(q[:5].numpy(), scalar_first=True).apply
    out = quat_apply(q[:5], v)  # (7, 5, 3)
    assert out.shape == (7, 5, 3)
    for i in range(7):
        np.testing.assert_allclose(out[i].numpy(), ref(v[i].expand(5, 3).numpy()), atol=1e-14)
    with pytest.raises(GtnInputError, match=r"R: expected shape \(\.\.\., 3, 3\)"):
        matrix_to_quat(torch.eye(4, dtype=f64))
    with pytest.raises(GtnInputError, match=r"v: expected shape \(\.\.\., 3\)"):
        quat_apply(q[:2], torch.zeros(2, 4, dtype=f64))
    # gradients of the conversions agree with finite differences
    qq = q[:3].clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda a: quat_apply(a / a.norm(dim=-1, keepdim=True), v[0]), (qq,))
    assert torch.autograd.gradcheck(quat_to_matrix, (qq,))
    Rg = Rm[:4].clone().requires_grad_()
    assert torch.autograd.gradcheck(matrix_to_quat, (Rg,))


def test_log_matches_scipy_rotvec_and_is_sign_invariant():
    q = rand_quat(200, 3)
    ref = torch.tensor(to_rot(q).as_rotvec())
    assert torch.allclose(quat_log(q), ref, atol=1e-12)
    assert torch.allclose(quat_log(-q), ref, atol=1e-12)
    assert (quat_log(q).norm(dim=-1) <= math.pi + 1e-12).all()


def test_log_exp_round_trip_near_zero_and_180_degrees():
    g = torch.Generator().manual_seed(4)
    axis = torch.nn.functional.normalize(torch.randn(6, 3, generator=g, dtype=f64), dim=-1)
    for angle in [0.0, 1e-12, 1e-7, 1e-3, 1.0, math.pi - 1e-7, math.pi]:
        v = axis * angle
        q = quat_exp(v)
        assert torch.allclose(q.norm(dim=-1), torch.ones(6, dtype=f64), atol=1e-15)
        back = quat_log(q)
        if angle < math.pi:
            assert torch.allclose(back, v, atol=1e-12, rtol=1e-9), angle
        else:  # +pi axis and -pi axis are the same rotation
            assert torch.allclose(back.norm(dim=-1), torch.full((6,), math.pi, dtype=f64))
            assert same_rotation(quat_exp(back), q)
        assert same_rotation(quat_exp(quat_log(-q)), q)
    # exactly 180 degrees about x, either sign
    for q in [torch.tensor([0.0, 1, 0, 0], dtype=f64), torch.tensor([-0.0, -1, 0, 0], dtype=f64)]:
        assert torch.allclose(quat_log(q).abs(), torch.tensor([math.pi, 0, 0], dtype=f64))


def test_body_log_map_is_rotation_from_base():
    mu, q = rand_quat(50, 5), rand_quat(50, 6)
    ref = torch.tensor((to_rot(mu).inv() * to_rot(q)).as_rotvec())
    assert torch.allclose(quat_log_map(mu, q), ref, atol=1e-12)
    assert torch.allclose(quat_log_map(mu, -q), ref, atol=1e-12)
    assert same_rotation(quat_exp_map(mu, quat_log_map(mu, q)), q)
    assert torch.allclose(quat_angle(mu, q), ref.norm(dim=-1), atol=1e-12)
    # left multiplication by a common frame leaves the body-convention log unchanged
    f = rand_quat(1, 7)
    assert torch.allclose(quat_log_map(quat_multiply(f, mu), quat_multiply(f, q)), ref, atol=1e-12)


def test_right_jacobians_match_finite_differences():
    g = torch.Generator().manual_seed(8)
    for angle in [0.0, 1e-6, 0.5, 2.0, 3.0]:
        u = torch.nn.functional.normalize(torch.randn(3, generator=g, dtype=f64), dim=0) * angle
        eps = 1e-6
        Jinv = torch.stack(
            [
                (
                    quat_log(quat_multiply(quat_exp(u), quat_exp(eps * e)))
                    - quat_log(quat_multiply(quat_exp(u), quat_exp(-eps * e)))
                )
                / (2 * eps)
                for e in torch.eye(3, dtype=f64)
            ],
            -1,
        )
        assert torch.allclose(so3_right_jacobian_inv(u), Jinv, atol=1e-7), angle
        assert torch.allclose(
            so3_right_jacobian(u) @ so3_right_jacobian_inv(u), torch.eye(3, dtype=f64), atol=1e-12
        )


def test_normalize_validates():
    q = quat_normalize([1.0, 0.0, 0.0, 1e-4])
    assert torch.allclose(q.norm(), torch.tensor(1.0, dtype=f64))
    with pytest.raises(GtnInputError, match="unit norm"):
        quat_normalize([1.0, 1.0, 0.0, 0.0], name="q_goal")
    with pytest.raises(GtnInputError, match="non-finite"):
        quat_normalize([float("nan"), 0.0, 0.0, 1.0])
    with pytest.raises(GtnInputError, match=r"\(\.\.\., 4\)"):
        quat_normalize([1.0, 0.0, 0.0])


def test_karcher_mean_matches_scipy_and_is_stationary():
    rng = np.random.default_rng(0)
    center = Rotation.random(random_state=1)
    rots = center * Rotation.from_rotvec(rng.normal(0, 0.05, (40, 3)))
    q = torch.tensor(rots.as_quat(scalar_first=True))
    flip = torch.tensor(rng.choice([-1.0, 1.0], 40))[:, None]
    w = torch.tensor(rng.uniform(0.1, 1.0, 40))
    mu = quat_karcher_mean(q * flip, w)
    ref = torch.tensor(rots.mean(weights=w.numpy()).as_quat(scalar_first=True))
    # scipy's mean is the chordal L2 mean: equal to the geodesic mean to third order in the spread
    assert quat_angle(mu, ref) < 1e-5
    # first-order optimality of the geodesic mean (independent of scipy)
    assert (w[:, None] * quat_log_map(mu, q)).sum(0).norm() < 1e-10

    # brute-force minimisation of the weighted squared geodesic distance
    def cost(v):
        m = quat_exp_map(mu, torch.tensor(v))
        return float((w * quat_angle(m, q) ** 2).sum())

    res = minimize(cost, np.zeros(3), method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-16})
    assert np.linalg.norm(res.x) < 1e-6
    # batched = one by one
    qs = torch.stack([q, q.flip(0), q[:, [0, 2, 1, 3]]])
    ws = torch.stack([w, w.flip(0), w])
    mb = quat_karcher_mean(qs, ws)
    for i in range(3):
        assert same_rotation(mb[i], quat_karcher_mean(qs[i], ws[i]), atol=1e-12)


# ------------------------------------------------------------------------------------------------ poses
def test_pose_ops_match_homogeneous_matrices():
    a, b = rand_pose(10, 1), rand_pose(10, 2)
    Ta, Tb = pose_to_matrix(a), pose_to_matrix(b)
    assert torch.allclose(pose_to_matrix(pose_compose(a, b)), Ta @ Tb, atol=1e-12)
    assert torch.allclose(pose_to_matrix(pose_inverse(a)), torch.linalg.inv(Ta), atol=1e-12)
    assert torch.allclose(pose_to_matrix(relative_pose(a, b)), torch.linalg.inv(Ta) @ Tb, atol=1e-12)
    p = torch.randn(10, 3, dtype=f64)
    ref = (Ta @ torch.cat([p, torch.ones(10, 1, dtype=f64)], -1)[..., None])[:, :3, 0]
    assert torch.allclose(pose_apply(a, p), ref, atol=1e-12)
    with pytest.raises(GtnInputError, match=r"\(\.\.\., 7\)"):
        validate_pose(torch.zeros(3, 6))
    with pytest.raises(GtnInputError, match="unit norm"):
        validate_pose(torch.tensor([0, 0, 0, 2.0, 0, 0, 0]))


# --------------------------------------------------------------------------------------------- manifold
def test_manifold_layout_log_exp_and_description():
    m = robot_pose_manifold()
    assert (m.embed_dim, m.tangent_dim) == (8, 7)
    assert m.quaternion_blocks() == [1] and m.position_blocks() == [0]
    g = torch.Generator().manual_seed(3)
    base = torch.cat(
        [torch.randn(5, 3, generator=g, dtype=f64), rand_quat(5, 3), torch.rand(5, 1, dtype=f64)], -1
    )
    x = torch.cat(
        [torch.randn(5, 3, generator=g, dtype=f64), rand_quat(5, 4), torch.rand(5, 1, dtype=f64)], -1
    )
    v = m.log(base, x)
    assert v.shape == (5, 7)
    assert torch.allclose(v[:, :3], x[:, :3] - base[:, :3])
    assert torch.allclose(v[:, 3:6], quat_log_map(base[:, 3:7], x[:, 3:7]))
    y = m.exp(base, v)
    assert torch.allclose(y[:, :3], x[:, :3]) and same_rotation(y[:, 3:7], x[:, 3:7])
    assert Manifold.from_description(m.describe()) == m
    e = euclidean(5)
    assert (e.embed_dim, e.tangent_dim, e.is_euclidean) == (5, 5, True)
    with pytest.raises(GtnInputError, match=r"\(\.\.\., 8\)"):
        m.validate(torch.zeros(3, 7), name="obs")
    with pytest.raises(GtnInputError, match="quaternion block"):
        m.validate(torch.zeros(3, 8), name="obs")
    with pytest.raises(GtnInputError):
        Euclidean(2, position=True)
    with pytest.raises(GtnInputError, match="unknown type"):
        Manifold.from_description([{"type": "sphere"}])


def test_manifold_mean_matches_blocks():
    m = Manifold([Euclidean(2), Quaternion()])
    q = rand_quat(30, 9)
    e = torch.randn(30, 2, dtype=f64)
    w = torch.rand(30, dtype=f64)
    mu = m.mean(torch.cat([e, q], -1), w)
    assert torch.allclose(mu[:2], (w[:, None] * e).sum(0) / w.sum())
    assert same_rotation(mu[2:], quat_karcher_mean(q, w), atol=1e-12)


# ----------------------------------------------------------------------------------------------- frames
def test_pose_frames_match_relative_poses_and_transform_covariances():
    m = robot_pose_manifold()
    poses = rand_pose(3, 11)
    F = Frames.from_poses(poses, m)
    x = torch.cat([torch.randn(7, 3, dtype=f64), rand_quat(7, 12), torch.rand(7, 1, dtype=f64)], -1)
    xl = F.world_to_local(x)  # (P, T, E)
    assert xl.shape == (3, 7, 8)
    for p in range(3):
        rel = relative_pose(poses[p].expand(7, 7), x[:, :7])
        assert torch.allclose(xl[p, :, :3], rel[:, :3], atol=1e-12)
        assert same_rotation(xl[p, :, 3:7], rel[:, 3:], atol=1e-12)
        assert torch.allclose(xl[p, :, 7], x[:, 7])
    back, _ = F.local_to_world(xl)
    assert torch.allclose(back, x.expand(3, 7, 8), atol=1e-12)
    # covariances: position block rotated, orientation block unchanged (body convention). Check by
    # mapping samples around a local mean to the world and taking logs at the world mean.
    A = torch.randn(7, 7, dtype=f64)
    S = A @ A.T * 1e-2
    mu_l = x[:1]  # (1, E)
    samples = m.exp(mu_l, torch.randn(4000, 7, dtype=torch.float64) @ torch.linalg.cholesky(S).T)
    mu_w, S_w = F.local_to_world(mu_l.expand(3, 1, 8), S.expand(3, 1, 7, 7))
    for p in range(3):
        world = Frames.from_poses(poses[p : p + 1], m).local_to_world(samples[None])[0][0]
        u = m.log(mu_w[p, 0], world)
        # the tangent map is linear (exactly): the log of mapped samples is A_tan times the local logs
        u_local = m.log(mu_l, samples)
        assert torch.allclose(u, u_local @ F.A[p].T, atol=1e-9)
        R = quat_to_matrix(poses[p, 3:])
        assert torch.allclose(S_w[p, 0, :3, :3], R @ S[:3, :3] @ R.T, atol=1e-12)
        assert torch.allclose(S_w[p, 0, 3:6, 3:6], S[3:6, 3:6], atol=1e-12)
        assert torch.allclose(S_w[p, 0, 6, 6], S[6, 6])


def test_explicit_euclidean_frames():
    g = torch.Generator().manual_seed(0)
    A = torch.randn(2, 3, 3, generator=g, dtype=f64) + 3 * torch.eye(3, dtype=f64)
    b = torch.randn(2, 3, generator=g, dtype=f64)
    F = Frames(A, b)
    x = torch.randn(5, 3, generator=g, dtype=f64)
    xl = F.world_to_local(x)
    for p in range(2):
        assert torch.allclose(xl[p], torch.linalg.solve(A[p], (x - b[p]).T).T, atol=1e-12)
    S = torch.eye(3, dtype=f64).expand(2, 5, 3, 3)
    mw, Sw = F.local_to_world(xl, S)
    assert torch.allclose(mw, x.expand(2, 5, 3), atol=1e-12)
    assert torch.allclose(Sw[1, 0], A[1] @ A[1].T)
    with pytest.raises(GtnInputError, match="singular"):
        Frames(torch.zeros(2, 3, 3, dtype=f64), b)
    with pytest.raises(GtnInputError, match="A must have shape"):
        Frames(torch.zeros(2, 3, 2, dtype=f64), b)
    with pytest.raises(GtnInputError, match="no position"):
        Frames.from_poses(rand_pose(2), euclidean(3))
    # batched frames (N, P) agree with one-by-one
    Fb = Frames.stack([F, Frames(A.flip(0), b.flip(0))])
    xb = Fb.world_to_local(x)
    assert torch.allclose(xb[1, 0], xl[1]) and torch.allclose(xb[0], xl)


@pytest.mark.parametrize(
    "blocks",
    [
        "robot",
        (Quaternion(), Euclidean(2), Quaternion()),
        (Euclidean(3, position=True),),
    ],
)
def test_log_points_t_equals_pointwise_log(blocks):
    """The fused matmul log (EM's layout) against the per-block log, incl. w < 0 and a 180-degree case."""
    from gtn_torch.geometry.manifold import Manifold, robot_pose_manifold

    m = robot_pose_manifold() if blocks == "robot" else Manifold(list(blocks))
    gen = torch.Generator().manual_seed(0)

    def rnd(*shape):
        x = torch.randn(*shape, m.embed_dim, generator=gen, dtype=torch.float64)
        for b, s in zip(m.blocks, m.embed_slices):
            if isinstance(b, Quaternion):
                x[..., s] = x[..., s] / x[..., s].norm(dim=-1, keepdim=True)
        return x

    base, x = rnd(3, 2, 5), rnd(3, 1, 40)  # (..., K, E), (..., T, E) with broadcast batch dims
    if m.quaternion_blocks():
        s = m.embed_slices[m.quaternion_blocks()[0]]
        x[0, 0, 0, s] = torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=torch.float64)
        base[0, 0, 0, s] = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    got = m.log_points_t(base, x)
    want = m.log(base[..., :, None, :], x[..., None, :, :]).transpose(-1, -2)
    assert got.shape == (3, 2, 5, m.tangent_dim, 40)
    assert torch.allclose(got, want, atol=1e-13, rtol=0)
