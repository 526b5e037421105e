"""SE3 against scipy's Rotation and 4x4 matrices; the pose free functions and the other pose helpers
in the project against the one implementation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry import (
    SE3,
    matrix_to_pose,
    pose_apply,
    pose_compose,
    pose_identity,
    pose_in_frame,
    pose_inverse,
    pose_to_matrix,
    relative_pose,
    relative_pose_canonical,
    validate_pose,
)

f64 = torch.float64


def _random_poses(n, seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=rng)
    xyzw = R.as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], 1)
    wxyz *= rng.choice([-1.0, 1.0], size=(n, 1))  # both signs of the same rotation
    p = rng.normal(size=(n, 3))
    return torch.from_numpy(np.concatenate([p, wxyz], 1)), R, p


def _matrix(R: Rotation, p):
    T = np.zeros((len(p), 4, 4))
    T[:, :3, :3] = R.as_matrix()
    T[:, :3, 3] = p
    T[:, 3, 3] = 1.0
    return T


def test_se3_against_scipy_and_matrices():
    a, Ra, pa = _random_poses(50, 0)
    b, Rb, pb = _random_poses(50, 1)
    Ta, Tb = _matrix(Ra, pa), _matrix(Rb, pb)
    A, B = SE3(a), SE3(b)
    np.testing.assert_allclose(A.as_matrix().numpy(), Ta, atol=1e-12)
    np.testing.assert_allclose((A @ B).as_matrix().numpy(), Ta @ Tb, atol=1e-12)
    np.testing.assert_allclose(A.inverse().as_matrix().numpy(), np.linalg.inv(Ta), atol=1e-12)
    np.testing.assert_allclose(A.pose_in_frame(B).as_matrix().numpy(), np.linalg.inv(Ta) @ Tb, atol=1e-12)
    x = np.random.default_rng(2).normal(size=(50, 3))
    np.testing.assert_allclose(A.apply(torch.from_numpy(x)).numpy(), Ra.apply(x) + pa, atol=1e-12)
    # from_matrix gives w >= 0 and the same transform
    back = SE3.from_matrix(torch.from_numpy(Ta))
    assert bool((back.rotation_wxyz[:, 0] >= 0).all())
    np.testing.assert_allclose(back.as_matrix().numpy(), Ta, atol=1e-12)
    np.testing.assert_allclose(A.canonical().as_matrix().numpy(), Ta, atol=1e-12)
    # group laws and broadcasting
    ident = SE3.identity(50)
    torch.testing.assert_close((A @ A.inverse()).as_matrix(), ident.as_matrix(), atol=1e-12, rtol=0)
    one = A[3]
    assert one.batch_shape == () and (one @ B).batch_shape == (50,)
    np.testing.assert_allclose((one @ B).as_matrix().numpy(), Ta[3] @ Tb, atol=1e-12)


def test_se3_dtype_device_and_validation():
    a, _, _ = _random_poses(4, 3)
    A = SE3(a.to(torch.float32))
    assert (A @ A).xyz_wxyz.dtype == torch.float32 and A.as_matrix().dtype == torch.float32
    assert SE3.identity(2, dtype=torch.float32).xyz_wxyz.dtype == torch.float32
    with pytest.raises(GtnInputError, match=r"SE3: expected a tensor of shape \(\.\.\., 7\)"):
        SE3(torch.zeros(3, 6))
    with pytest.raises(GtnInputError, match=r"grasp: expected poses of shape \(\.\.\., 7\)"):
        SE3.from_xyz_wxyz(torch.zeros(6), name="grasp")
    with pytest.raises(GtnInputError, match="grasp: poses have non-finite"):
        SE3.from_xyz_wxyz(torch.tensor([0, 0, 0, 1.0, 0, 0, float("nan")]), name="grasp")
    with pytest.raises(GtnInputError, match="quaternion part"):
        SE3.from_xyz_wxyz(torch.tensor([0, 0, 0, 0.0, 0, 0, 0]), name="grasp")
    with pytest.raises(GtnInputError, match=r"expected shape \(\.\.\., 4, 4\)"):
        SE3.from_matrix(torch.eye(3))


def test_gradients_through_compose():
    a, _, _ = _random_poses(3, 4)
    b, _, _ = _random_poses(3, 5)
    a.requires_grad_()
    b.requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: (SE3(a) @ SE3(b).inverse()).xyz_wxyz, (a, b))


# ---------------------------------------------------------------------------- the old implementations
def _old_compose(a, b):  # gtn_torch.geometry.pose before the SE3 core (verbatim maths)
    from pytorch_kinematics.transforms import quaternion_apply, quaternion_raw_multiply

    pos = a[..., :3] + quaternion_apply(a[..., 3:], b[..., :3])
    return torch.cat([pos, quaternion_raw_multiply(a[..., 3:], b[..., 3:])], -1)


def _old_inverse(a):
    from pytorch_kinematics.transforms import quaternion_apply

    qi = a[..., 3:] * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=a.dtype)
    return torch.cat([-quaternion_apply(qi, a[..., :3]), qi], -1)


def test_free_functions_equal_old_and_each_other():
    a, _, _ = _random_poses(20, 6)
    b, _, _ = _random_poses(20, 7)
    x = torch.randn(20, 3, dtype=f64)
    torch.testing.assert_close(pose_compose(a, b), _old_compose(a, b), atol=1e-14, rtol=0)
    torch.testing.assert_close(pose_inverse(a), _old_inverse(a), atol=1e-14, rtol=0)
    torch.testing.assert_close(relative_pose(a, b), _old_compose(_old_inverse(a), b), atol=1e-13, rtol=0)
    torch.testing.assert_close(pose_in_frame(a, b), relative_pose(a, b), atol=0, rtol=0)
    torch.testing.assert_close(pose_apply(a, x), SE3(a).apply(x), atol=0, rtol=0)
    torch.testing.assert_close(matrix_to_pose(pose_to_matrix(a)), SE3(a).canonical().xyz_wxyz, atol=1e-12, rtol=0)
    assert torch.equal(pose_identity(2), SE3.identity(2).xyz_wxyz)
    torch.testing.assert_close(validate_pose(a), a, atol=1e-15, rtol=0)


def test_other_pose_helpers_equal_the_core():
    """The feature-level relative pose and the skill library's compose/inverse are the same transforms."""
    from gtn_torch.features import relative_pose as feature_relative_pose
    from gtn_torch.skills.library import compose_poses, inverse_pose

    a, _, _ = _random_poses(20, 8)
    b, _, _ = _random_poses(20, 9)
    torch.testing.assert_close(relative_pose_canonical(a, b), feature_relative_pose(a, b, "quat"), atol=1e-12, rtol=0)
    torch.testing.assert_close(compose_poses(a, b), (SE3(a) @ SE3(b)).canonical().xyz_wxyz, atol=1e-12, rtol=0)
    torch.testing.assert_close(inverse_pose(a), SE3(a).inverse().xyz_wxyz, atol=1e-12, rtol=0)
