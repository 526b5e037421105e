"""The skill model as a torch module: autograd through retrieval on R^3 x S^3, safe exp/log, clean imports."""

import subprocess
import sys

import pytest
import torch
from pytorch_kinematics.transforms import axis_angle_to_quaternion
from scipy.spatial.transform import Rotation

from gtn_torch.geometry.quaternion import quat_exp, quat_log, so3_right_jacobian, so3_right_jacobian_inv
from gtn_torch.skills import TPHSMM, make_reaching_dataset, retrieve

f64 = torch.float64


def test_public_api_and_module():
    import gtn_torch.skills as skills

    for name in ("TPHSMM", "retrieve", "SkillLibrary", "SkillSpec", "SkillDemo", "Retrieval", "load_model"):
        assert hasattr(skills, name), name
    assert issubclass(skills.TPHSMM, torch.nn.Module)


def test_pure_torch_packages_import_no_backends_simulator_plotting_hydra_or_lightning():
    code = (
        "import sys, gtn_torch.skills, gtn_torch.selectors, gtn_torch.control, gtn_torch.geometry, gtn_torch.features\n"
        "heavy = ('hydra', 'lightning', 'pytorch_lightning', 'mujoco', 'matplotlib', 'pytorch_kinematics')\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in heavy or m.startswith('gtn_torch.backends')]\n"
        "print(bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    # coordination (layer 2) may use the backend interface, but not the simulator, plotting, Hydra or Lightning
    code = (
        "import sys, gtn_torch.coordination\n"
        "heavy = ('hydra', 'lightning', 'pytorch_lightning', 'mujoco', 'matplotlib', 'pytorch_kinematics')\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in heavy or m.startswith('gtn_torch.backends.mujoco')]\n"
        "print(bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    # the re-export keeps the backends' own import of the type working
    from gtn_torch.backends.base import ReferenceTrajectory
    from gtn_torch.trajectory import ReferenceTrajectory as Core

    assert ReferenceTrajectory is Core


def test_quat_exp_log_match_references_and_have_finite_gradients_at_zero():
    torch.manual_seed(0)
    v = torch.randn(500, 3, dtype=f64) * torch.logspace(-9, 0.4, 500, dtype=f64)[:, None]
    assert torch.allclose(quat_exp(v), axis_angle_to_quaternion(v), atol=1e-15)
    q = quat_exp(v)
    ref = torch.from_numpy(Rotation.from_quat(q[:, [1, 2, 3, 0]].numpy()).as_rotvec())
    assert torch.allclose(quat_log(q), ref, atol=1e-14) and torch.allclose(quat_log(-q), ref, atol=1e-14)
    zero = torch.zeros(3, dtype=f64)
    J = torch.autograd.functional.jacobian(quat_exp, zero)
    assert torch.allclose(J, torch.cat([torch.zeros(1, 3, dtype=f64), 0.5 * torch.eye(3, dtype=f64)]))
    Jl = torch.autograd.functional.jacobian(quat_log, torch.tensor([1.0, 0, 0, 0], dtype=f64))
    assert torch.allclose(Jl[:, 1:], 2 * torch.eye(3, dtype=f64)) and (Jl[:, 0] == 0).all()
    for fn in (so3_right_jacobian, so3_right_jacobian_inv):
        assert torch.isfinite(torch.autograd.functional.jacobian(fn, zero)).all()
    for x in (v[:4], v[-4:], torch.tensor([[1e-6, 0, 0], [0, 0, 0.0], [0, 2e-5, 1e-5]], dtype=f64)):
        x = x.clone().requires_grad_()
        assert torch.autograd.gradcheck(quat_exp, (x,))
        assert torch.autograd.gradcheck(quat_log, (quat_exp(x).detach().requires_grad_(),))


@pytest.fixture(scope="module")
def small_skill():
    torch.set_num_threads(1)
    ds = make_reaching_dataset(n_demos=2, branches=("top",), components_per_branch=3, T=40, seed=0)
    return ds, TPHSMM.fit(ds.demos, ds.spec, ds.manifold)


class _Retrieve(torch.nn.Module):
    """Retrieval as a module call, so ``torch.func.functional_call`` can swap the model's parameters."""

    def __init__(self, model, start):
        super().__init__()
        self.model, self.start = model, start

    def forward(self, frames):
        kw = dict(n_steps=12, vel_weight=3.0, rotation_control_cost=1e-4)
        return retrieve(self.model, 0, frames, self.start, **kw).observations


def _retrieval_fn(ds, model):
    r = _Retrieve(model, ds.test_trajectories[0][0])
    off = torch.tril(model.raw_chol.detach(), -1)

    def f(mu, raw_diag, poses):
        raw = off + torch.diag_embed(raw_diag)
        return torch.func.functional_call(r, {"model.mu": mu, "model.raw_chol": raw}, (poses,))

    return f, (
        model.mu.detach().clone().requires_grad_(),
        model.raw_chol.detach().diagonal(dim1=-2, dim2=-1).clone().requires_grad_(),
        ds.test_frames[0].clone().requires_grad_(),
    )


def test_gradients_flow_through_retrieval_to_means_covariances_and_frames(small_skill):
    ds, model = small_skill
    f, (mu, raw_diag, poses) = _retrieval_fn(ds, model)
    out = f(mu, raw_diag, poses)
    # the same trajectory as the no-grad path (which runs another LQR backend: equal to rounding)
    plain = _Retrieve(model, ds.test_trajectories[0][0])(ds.test_frames[0])
    assert torch.allclose(out.detach(), plain, atol=1e-10) and not plain.requires_grad
    out[:, :7].square().sum().backward()
    for g in (mu.grad, raw_diag.grad, poses.grad):
        assert torch.isfinite(g).all() and g.abs().max() > 0
    # the means' quaternion parts and the frames' orientations get gradients too (S^3, not only R^3)
    assert mu.grad[..., 3:7].abs().max() > 0 and poses.grad[:, 3:7].abs().max() > 0
    # fewer inputs than the full check below keep this one fast
    assert torch.autograd.gradcheck(lambda p: f(mu.detach(), raw_diag.detach(), p), (poses,), eps=1e-6, atol=1e-5)


@pytest.mark.slow
def test_gradcheck_through_retrieval_on_the_pose_manifold(small_skill):
    ds, model = small_skill
    f, inputs = _retrieval_fn(ds, model)
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)
