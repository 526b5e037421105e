"""Unit quaternions (``wxyz``) and the S^3 tangent space in the body convention.

Everything is batched over leading dimensions ``(...)`` and float64-friendly. Pure torch: products,
rotation of vectors and matrix conversions are written here (a few lines each, tested against scipy's
``Rotation``) rather than taken from ``pytorch_kinematics``, whose package import loads MuJoCo and matplotlib.
The exp map has a Taylor branch at zero rotation (finite gradient there); the module also holds
validation, sign handling, the body-convention log/exp maps, the right Jacobian of SO(3) and the
weighted Karcher mean.

Convention (docs/design.md): ``Log_mu(q) = log(mu^* ⊗ q)`` as a rotation vector (radians, the full
rotation angle, not the half angle), ``Exp_mu(v) = mu ⊗ exp(v)``. ``q`` and ``-q`` are the same
rotation; the log map always returns the shortest rotation (angle in [0, pi]).
"""

from __future__ import annotations

import torch

from gtn_torch.errors import GtnInputError

__all__ = [
    "quat_multiply",
    "quat_conjugate",
    "quat_inverse",
    "quat_canonical",
    "quat_normalize",
    "quat_identity",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_apply",
    "quat_exp",
    "quat_log",
    "quat_log_map",
    "quat_exp_map",
    "quat_angle",
    "so3_right_jacobian",
    "so3_right_jacobian_inv",
    "quat_karcher_mean",
]

# Default tolerance on |norm - 1| before a quaternion is rejected as "not unit" (then renormalised).
UNIT_TOL = 1e-3


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a ⊗ b``; a: (..., 4), b: (..., 4) broadcastable -> (..., 4).

    The sign is left as it comes (no ``w >= 0`` standardisation) so trajectories stay continuous.
    """
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        -1,
    )


def quat_conjugate(q: torch.Tensor) -> torch.Tensor:
    """``q^*`` = (w, -x, -y, -z); q: (..., 4) -> (..., 4)."""
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def quat_inverse(q: torch.Tensor) -> torch.Tensor:
    """``q^-1 = q^* / |q|^2`` (equals the conjugate for unit quaternions); q: (..., 4) -> (..., 4)."""
    return quat_conjugate(q) / (q * q).sum(-1, keepdim=True)


def quat_canonical(q: torch.Tensor) -> torch.Tensor:
    """Choose the sign with ``w >= 0``; q: (..., 4) -> (..., 4)."""
    return torch.where(q[..., :1] < 0, -q, q)


def quat_identity(*batch: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """Identity rotation(s) of shape (*batch, 4)."""
    q = torch.zeros(*batch, 4, dtype=dtype, device=device)
    q[..., 0] = 1.0
    return q


def quat_normalize(q, name: str = "q", tol: float = UNIT_TOL) -> torch.Tensor:
    """Validate and renormalise quaternions.

    Args:
        q: (..., 4) wxyz quaternions (tensor or array-like; converted to float64 unless a floating tensor).
        name: argument name used in error messages.
        tol: largest accepted ``|norm - 1|``.

    Returns:
        (..., 4) exactly unit quaternions (sign untouched).

    Raises:
        GtnInputError: wrong last dimension, non-finite entries, or a norm off by more than ``tol``.
    """
    q = torch.as_tensor(q) if isinstance(q, torch.Tensor) else torch.as_tensor(q, dtype=torch.float64)
    if not q.is_floating_point():
        q = q.to(torch.float64)
    if q.ndim == 0 or q.shape[-1] != 4:
        raise GtnInputError(f"{name}: expected quaternions of shape (..., 4) wxyz, got {tuple(q.shape)}")
    if not torch.isfinite(q).all():
        raise GtnInputError(f"{name}: quaternions have non-finite entries")
    norm = q.norm(dim=-1, keepdim=True)
    bad = (norm - 1.0).abs() > tol
    if bad.any():
        worst = norm[bad].flatten()[0].item()
        raise GtnInputError(
            f"{name}: quaternions must be unit norm (|norm - 1| <= {tol}); {int(bad.sum())} are "
            f"not, e.g. norm {worst:.6g}"
        )
    return q / norm


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices; q: (..., 4) -> (..., 3, 3) (a non-unit ``q`` gives the rotation of ``q / |q|``)."""
    w, x, y, z = q.unbind(-1)
    s = 2.0 / (q * q).sum(-1)
    m = torch.stack(
        (
            1 - s * (y * y + z * z),
            s * (x * y - z * w),
            s * (x * z + y * w),
            s * (x * y + z * w),
            1 - s * (x * x + z * z),
            s * (y * z - x * w),
            s * (x * z - y * w),
            s * (y * z + x * w),
            1 - s * (x * x + y * y),
        ),
        -1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Quaternions with ``w >= 0``; R: (..., 3, 3) -> (..., 4).

    Shepperd's method: four candidate quaternions, each scaled by one of ``4 w^2, 4 x^2, 4 y^2, 4 z^2``
    (from the trace and diagonal); the one with the largest denominator is well conditioned and picked.
    """
    if R.shape[-2:] != (3, 3):
        raise GtnInputError(f"R: expected shape (..., 3, 3), got {tuple(R.shape)}")
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = R.reshape(R.shape[:-2] + (9,)).unbind(-1)
    q_abs = torch.stack(
        (1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22), -1
    ).clamp_min(0.0).sqrt()  # (..., 4): 2|w|, 2|x|, 2|y|, 2|z|
    cand = torch.stack(
        (
            torch.stack((q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01), -1),
            torch.stack((m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20), -1),
            torch.stack((m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21), -1),
            torch.stack((m10 - m01, m20 + m02, m21 + m12, q_abs[..., 3] ** 2), -1),
        ),
        -2,
    )  # row i: the quaternion times 4 |q_i|
    # The floor only guards the division for rows that are not picked (the picked one has q_abs >= 1).
    cand = cand / (2.0 * q_abs[..., None].clamp_min(0.1))
    idx = q_abs.argmax(-1)[..., None, None].expand(*q_abs.shape[:-1], 1, 4)
    return quat_canonical(cand.gather(-2, idx).squeeze(-2))


def quat_apply(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors: ``R(q) v``; q: (..., 4) unit, v: (..., 3) -> (..., 3) (broadcast).

    ``v + w t + u x t`` with ``u`` the vector part and ``t = 2 u x v``: two cross products instead of two
    quaternion products.
    """
    if v.shape[-1] != 3:
        raise GtnInputError(f"v: expected shape (..., 3), got {tuple(v.shape)}")
    u = q[..., 1:]
    t = 2.0 * _cross(u, v)
    return v + q[..., :1] * t + _cross(u, t)


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a x b`` with full broadcasting (``torch.linalg.cross`` needs equal ranks); (..., 3) -> (..., 3)."""
    ax, ay, az = a.unbind(-1)
    bx, by, bz = b.unbind(-1)
    return torch.stack((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx), -1)


# Below this rotation angle (rad) exp / log use Taylor series: exact to float64 precision there, and the
# gradient at zero rotation is finite (the closed forms divide 0 by 0).
_SMALL_ANGLE = 1e-4


def quat_exp(v: torch.Tensor) -> torch.Tensor:
    """Rotation vector to unit quaternion; v: (..., 3) radians -> (..., 4) (w >= 0 for |v| <= pi).

    ``(cos(th/2), sin(th/2) v / th)`` with ``th = |v|``; near zero the Taylor series (differentiable at 0)."""
    th2 = (v * v).sum(-1, keepdim=True)
    small = th2 < _SMALL_ANGLE**2
    th = torch.where(small, torch.ones_like(th2), th2).sqrt()
    w = torch.where(small, 1.0 - th2 / 8.0 + th2 * th2 / 384.0, torch.cos(0.5 * th))
    s = torch.where(small, 0.5 - th2 / 48.0 + th2 * th2 / 3840.0, torch.sin(0.5 * th) / th)
    return torch.cat([w, s * v], -1)


def quat_log(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion to the shortest rotation vector; q: (..., 4) -> (..., 3), norm in [0, pi].

    ``q`` and ``-q`` give the same result except at exactly 180 degrees (w = 0), where both
    ``+pi axis`` and ``-pi axis`` are correct and the sign of the vector part decides. Scale
    invariant (a non-unit q gives the rotation of q / |q|).
    """
    w = q[..., :1]
    v = q[..., 1:]
    n2 = (v * v).sum(-1, keepdim=True)  # (vector_norm on a strided slice is ~10x slower)
    aw = w.abs()
    # Angle 2 atan2(|v|, |w|) in [0, pi] is the shortest rotation. Where |v| is tiny against |w| the Taylor
    # series of 2 atan(n / |w|) / n keeps value and gradient finite (no in-place ops: autograd runs through).
    # copysign flips v when w < 0 (q -> -q).
    small = n2 < (_SMALL_ANGLE**2) * (w * w)
    n = torch.where(small | (n2 == 0), torch.ones_like(n2), n2).sqrt()
    aws = torch.where(small, aw, torch.ones_like(aw))
    r2 = n2 / (aws * aws)
    scale = torch.where(small, 2.0 * (1.0 - r2 / 3.0 + r2 * r2 / 5.0) / aws, 2.0 * torch.atan2(n, aw) / n)
    return v * torch.copysign(scale, w)


def _left_matrix(a: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) matrix ``L(a)`` with ``a ⊗ b = L(a) b``; a: (..., 4)."""
    w, x, y, z = a.unbind(-1)
    return torch.stack(
        [
            torch.stack([w, -x, -y, -z], -1),
            torch.stack([x, w, -z, y], -1),
            torch.stack([y, z, w, -x], -1),
            torch.stack([z, -y, x, w], -1),
        ],
        -2,
    )


def quat_log_map(base: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Body-convention log map ``Log_base(q) = log(base^* ⊗ q)``; base, q: (..., 4) broadcastable
    -> (..., 3).
    """
    # One broadcast matrix-vector product is ~5x faster than the 16-term product when many q share a base.
    return quat_log(torch.einsum("...ij,...j->...i", _left_matrix(quat_conjugate(base)), q))


def quat_exp_map(base: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Body-convention exp map ``Exp_base(v) = base ⊗ exp(v)``; base: (..., 4), v: (..., 3) -> (..., 4)."""
    return quat_multiply(base, quat_exp(v))


def quat_angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Rotation angle between two orientations in [0, pi]; a, b: (..., 4) -> (...)."""
    dot = (a * b).sum(-1).abs()
    cross = quat_multiply(quat_conjugate(a), b)[..., 1:].norm(dim=-1)
    return 2.0 * torch.atan2(cross, dot)


def _hat(v: torch.Tensor) -> torch.Tensor:
    """Skew matrix; v: (..., 3) -> (..., 3, 3) with ``hat(v) w = v x w``."""
    z = torch.zeros_like(v[..., 0])
    x, y, w = v.unbind(-1)
    return torch.stack(
        [torch.stack([z, -w, y], -1), torch.stack([w, z, -x], -1), torch.stack([-y, x, z], -1)], -2
    )


def so3_right_jacobian(v: torch.Tensor) -> torch.Tensor:
    """Right Jacobian of SO(3): ``exp(v + d) ≈ exp(v) ⊗ exp(J_r(v) d)``; v: (..., 3) -> (..., 3, 3)."""
    th2 = (v * v).sum(-1)[..., None, None]
    small = th2 < 1e-8  # |v| < 1e-4; the sqrt only sees safe values (its gradient at 0 is NaN)
    ths = torch.where(small, torch.ones_like(th2), th2).sqrt()
    # Taylor expansions below 1e-4 rad keep the coefficients accurate to float64 precision.
    a = torch.where(small, 0.5 - th2 / 24.0, (1.0 - torch.cos(ths)) / ths**2)
    b = torch.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - torch.sin(ths)) / ths**3)
    K = _hat(v)
    eye = torch.eye(3, dtype=v.dtype, device=v.device)
    return eye - a * K + b * (K @ K)


def so3_right_jacobian_inv(v: torch.Tensor) -> torch.Tensor:
    """Inverse right Jacobian: ``log(exp(v) ⊗ exp(d)) ≈ v + J_r^-1(v) d``; v: (..., 3) -> (..., 3, 3).

    Singular at |v| = 2 pi; for shortest rotations (|v| <= pi) it is well defined.
    """
    th2 = (v * v).sum(-1)[..., None, None]
    small = th2 < 1e-8  # |v| < 1e-4; the sqrt only sees safe values (its gradient at 0 is NaN)
    ths = torch.where(small, torch.ones_like(th2), th2).sqrt()
    c = torch.where(
        small,
        1.0 / 12.0 + th2 / 720.0,
        1.0 / ths**2 - (1.0 + torch.cos(ths)) / (2.0 * ths * torch.sin(ths)),
    )
    K = _hat(v)
    eye = torch.eye(3, dtype=v.dtype, device=v.device)
    return eye + 0.5 * K + c * (K @ K)


def quat_karcher_mean(
    q: torch.Tensor,
    weights: torch.Tensor | None = None,
    init: torch.Tensor | None = None,
    max_iter: int = 50,
    tol: float = 1e-12,
) -> torch.Tensor:
    """Weighted Karcher (Riemannian / geodesic L2) mean of rotations, batched.

    Minimises ``sum_i w_i |Log_mu(q_i)|^2``. Initialised at ``init`` or, by default, at the chordal
    (Markley) mean: the dominant eigenvector of ``sum_i w_i q_i q_i^T`` (sign invariant). Then
    ``mu <- mu ⊗ exp(sum_i w_i Log_mu(q_i) / sum_i w_i)`` until the step is below ``tol`` radians.

    Args:
        q: (..., N, 4) unit quaternions (either sign).
        weights: (..., N) non-negative weights, or None for uniform.
        init: (..., 4) starting estimate, or None.
        max_iter: iteration cap.
        tol: stop when the largest step norm is below this (radians).

    Returns:
        (..., 4) the mean with ``w >= 0``. Batches whose weights sum to 0 return the initial estimate.
    """
    if weights is None:
        weights = torch.ones(q.shape[:-1], dtype=q.dtype, device=q.device)
    wsum = weights.sum(-1, keepdim=True)
    wn = weights / wsum.clamp_min(torch.finfo(q.dtype).tiny)  # (..., N)
    if init is None:
        M = torch.einsum("...n,...ni,...nj->...ij", wn, q, q)
        mu = torch.linalg.eigh(M)[1][..., :, -1]
        # A zero-weight batch has M = 0; any unit vector is fine there.
        mu = torch.where(wsum > 0, mu, torch.zeros_like(mu) + q.new_tensor([1.0, 0.0, 0.0, 0.0]))
    else:
        mu = init.expand(q.shape[:-2] + (4,)).clone()
    mu = mu / mu.norm(dim=-1, keepdim=True)
    for _ in range(max_iter):
        v = (wn[..., None] * quat_log_map(mu[..., None, :], q)).sum(-2)  # (..., 3)
        mu = quat_exp_map(mu, v)
        mu = mu / mu.norm(dim=-1, keepdim=True)
        if v.numel() == 0 or v.norm(dim=-1).max() < tol:
            break
    return quat_canonical(mu)
