"""Low-level control of the MuJoCo Panda: operational-space torque control and damped-least-squares IK.

The controller runs at the simulation time step, so it is plain numpy + MuJoCo calls on preallocated
arrays (no torch in the inner loop). The law, per step (after ``mj_step1``, so kinematics, the
factorised mass matrix and ``qfrc_bias`` are those of the current state)::

    e      = [p_ref - p,  quat2vel(q_ref ⊗ q^*)]                  (6,) world frame
    a      = a_ref + Kp e + Kd (v_ref - J qd)                      (6,)
    Lambda = (J M^-1 J^T + 1e-4 I)^-1                              (6, 6)
    tau    = J^T Lambda a + N^T (kp_null (q_home - q) - kd_null qd) + qfrc_bias
    N^T    = I - J^T Jbar^T,   Jbar = M^-1 J^T Lambda              (dynamically consistent null space)

computed as ``tau = J^T Lambda (a - J M^-1 tau0) + tau0 + qfrc_bias`` with one Cholesky solve of
``Lambda^-1`` (MuJoCo's ``mju_cholFactor``/``mju_cholSolve``: numpy.linalg's per-call overhead was a
third of the step time).

clipped to the Panda's torque limits. ``Kd = 2 sqrt(Kp)`` (critically damped for the unit-mass task
dynamics that Lambda produces).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from gtn_torch.backends.mujoco.scene import ARM_ACTUATORS, ARM_JOINTS, EE_SITE, HOME_QPOS
from gtn_torch.errors import GtnInputError

# ---------------------------------------------------------------------------------------------------
# Quaternion helpers (numpy, wxyz), vectorised over leading dimensions
# ---------------------------------------------------------------------------------------------------


def quat_mul_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b``; a, b: (..., 4) wxyz -> (..., 4)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj_np(q: np.ndarray) -> np.ndarray:
    """Conjugate; q: (..., 4) -> (..., 4)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_log_np(q: np.ndarray) -> np.ndarray:
    """Rotation vector (radians) of unit quaternions, shortest way; q: (..., 4) -> (..., 3)."""
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    # angle / s -> 2 as s -> 0
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)
    return v * scale


def quat_slerp_np(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation; q0, q1: (N, 4) with q0·q1 >= 0, t: (N,) in [0, 1] -> (N, 4)."""
    dot = np.clip(np.sum(q0 * q1, axis=-1), -1.0, 1.0)
    theta = np.arccos(dot)
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(small, t, np.sin(t * theta) / safe)
    out = w0[:, None] * q0 + w1[:, None] * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------------------------------
# Reference densification
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class DenseReference:
    """A Cartesian reference sampled at the simulation time step.

    Attributes:
        times: (N,) seconds from the start, ``k * dt``.
        pos: (N, 3) positions (linear interpolation of the knots).
        quat: (N, 4) wxyz orientations (slerp between knots).
        vel: (N, 6) feed-forward twist ``[v, omega]`` in the world frame.
        acc: (N, 6) feed-forward acceleration.
        gripper: (N,) gripper command in [0, 1].
    """

    times: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    gripper: np.ndarray

    def __len__(self) -> int:
        return self.times.shape[0]


def densify_reference(
    times: np.ndarray, poses: np.ndarray, gripper: np.ndarray, dt: float
) -> DenseReference:
    """Sample a knot reference at ``dt``.

    Args:
        times: (T,) increasing knot times in seconds (>= 0); before ``times[0]`` the first knot is held.
        poses: (T, 7) knot poses ``[x, y, z, qw, qx, qy, qz]``.
        gripper: (T,) gripper commands.
        dt: sample period (the simulation time step).

    Returns:
        a DenseReference with ``N = floor(times[-1] / dt) + 1`` samples. Feed-forward velocities are
        the knots' finite-difference velocities (``np.gradient``) interpolated linearly, and the
        accelerations their gradient; a single knot gives zero feed-forward.
    """
    times = np.asarray(times, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    gripper = np.asarray(gripper, dtype=np.float64)
    T = times.shape[0]
    if times.ndim != 1 or poses.shape != (T, 7) or gripper.shape != (T,) or T == 0:
        raise GtnInputError(
            f"densify_reference: expected times (T,), poses (T, 7), gripper (T,) with T >= 1; got "
            f"{times.shape}, {poses.shape}, {gripper.shape}"
        )
    if T > 1 and np.any(np.diff(times) <= 0):
        raise GtnInputError("densify_reference: times must be strictly increasing")
    if times[0] < 0:
        raise GtnInputError(f"densify_reference: times must be >= 0, got times[0] = {times[0]}")
    quats = poses[:, 3:] / np.linalg.norm(poses[:, 3:], axis=-1, keepdims=True)
    # Consecutive quaternions on the same hemisphere so that slerp takes the short way.
    for k in range(1, T):
        if np.dot(quats[k], quats[k - 1]) < 0:
            quats[k] = -quats[k]
    n = int(math.floor(times[-1] / dt + 1e-9)) + 1
    t = np.arange(n) * dt
    pos = np.stack([np.interp(t, times, poses[:, i]) for i in range(3)], axis=-1)
    grip = np.interp(t, times, gripper)
    if T == 1:
        quat = np.repeat(quats[:1], n, axis=0)
        zeros = np.zeros((n, 6))
        return DenseReference(t, pos, quat, zeros, zeros.copy(), grip)

    seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, T - 2)
    frac = np.clip((t - times[seg]) / (times[seg + 1] - times[seg]), 0.0, 1.0)
    quat = quat_slerp_np(quats[seg], quats[seg + 1], frac)

    # Knot velocities: positions by np.gradient; angular by the time-weighted mean of the adjacent
    # segments' world-frame angular velocities log(q_{k+1} ⊗ q_k^*) / dt_k (what np.gradient does).
    lin = np.gradient(poses[:, :3], times, axis=0)
    dts = np.diff(times)
    omega_seg = quat_log_np(quat_mul_np(quats[1:], quat_conj_np(quats[:-1]))) / dts[:, None]  # (T-1, 3)
    ang = np.empty((T, 3))
    ang[0], ang[-1] = omega_seg[0], omega_seg[-1]
    if T > 2:
        w_prev, w_next = dts[1:, None], dts[:-1, None]
        ang[1:-1] = (w_prev * omega_seg[:-1] + w_next * omega_seg[1:]) / (w_prev + w_next)
    knot_vel = np.concatenate([lin, ang], axis=-1)
    knot_acc = np.gradient(knot_vel, times, axis=0)
    vel = np.stack([np.interp(t, times, knot_vel[:, i]) for i in range(6)], axis=-1)
    acc = np.stack([np.interp(t, times, knot_acc[:, i]) for i in range(6)], axis=-1)
    return DenseReference(t, pos, quat, vel, acc, grip)


# ---------------------------------------------------------------------------------------------------
# Operational-space controller
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class OSCGains:
    """Gains of the operational-space controller (per unit task-space mass).

    ``kd_* = None`` means critically damped, ``2 sqrt(kp_*)``.
    """

    kp_pos: float = 1500.0
    kp_rot: float = 1500.0
    kd_pos: float | None = None
    kd_rot: float | None = None
    kp_null: float = 20.0
    kd_null: float | None = None
    regularization: float = 1e-4

    def __post_init__(self) -> None:
        for name in ("kp_pos", "kp_rot", "kp_null", "regularization"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise GtnInputError(f"OSCGains.{name} must be finite and >= 0, got {value}")


class OperationalSpaceController:
    """Operational-space torque control of the Panda's tool site (see the module docstring).

    Args:
        model: the compiled scene.
        gains: OSCGains.
        site: the controlled site (default ``EE_SITE``).
        home_qpos: (7,) posture the null-space term pulls toward.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        gains: OSCGains | None = None,
        site: str = EE_SITE,
        home_qpos: np.ndarray = HOME_QPOS,
    ) -> None:
        self.model = model
        self.gains = gains or OSCGains()
        self.site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if self.site_id < 0:
            raise GtnInputError(f"OperationalSpaceController: model has no site {site!r}")
        self.qpos_adr = np.array([model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self.dof_adr = np.array([model.joint(j).dofadr[0] for j in ARM_JOINTS])
        self.act_ids = np.array([model.actuator(a).id for a in ARM_ACTUATORS])
        # Contiguous index ranges make the per-step slicing cheap (the arm comes first in the tree).
        self._qs = slice(int(self.qpos_adr[0]), int(self.qpos_adr[0]) + 7)
        self._ds = slice(int(self.dof_adr[0]), int(self.dof_adr[0]) + 7)
        assert np.all(np.diff(self.qpos_adr) == 1) and np.all(np.diff(self.dof_adr) == 1)
        self.torque_limit = model.actuator_ctrlrange[self.act_ids, 1].copy()
        self.home_qpos = np.asarray(home_qpos, dtype=np.float64).copy()
        if self.home_qpos.shape != (7,):
            raise GtnInputError(f"home_qpos: expected shape (7,), got {self.home_qpos.shape}")
        g = self.gains
        kd_pos = 2.0 * math.sqrt(g.kp_pos) if g.kd_pos is None else g.kd_pos
        kd_rot = 2.0 * math.sqrt(g.kp_rot) if g.kd_rot is None else g.kd_rot
        self.kp = np.array([g.kp_pos] * 3 + [g.kp_rot] * 3)
        self.kd = np.array([kd_pos] * 3 + [kd_rot] * 3)
        self.kp_null = g.kp_null
        self.kd_null = 2.0 * math.sqrt(g.kp_null) if g.kd_null is None else g.kd_null
        self.reg = g.regularization * np.eye(6)
        nv = model.nv
        self._J = np.zeros((6, nv))
        self._JMinv = np.zeros((6, nv))
        self._quat = np.zeros(4)
        self._quat_conj = np.zeros(4)
        self._quat_err = np.zeros(4)
        self._err = np.zeros(6)
        self._lam_inv = np.zeros((6, 6))
        self._force = np.zeros(6)

    def site_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Current site position (3,) and wxyz quaternion (4,) (copies)."""
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[self.site_id])
        return data.site_xpos[self.site_id].copy(), quat

    def compute(
        self,
        data: mujoco.MjData,
        pos_ref: np.ndarray,
        quat_ref: np.ndarray,
        vel_ref: np.ndarray,
        acc_ref: np.ndarray,
    ) -> np.ndarray:
        """Write the arm torques into ``data.ctrl`` and return the (6,) pose error ``[e_pos, e_rot]``.

        Call after ``mj_step1`` (or ``mj_forward``): uses the current kinematics, factorised mass
        matrix and bias forces. pos_ref (3,), quat_ref (4,) wxyz, vel_ref (6,), acc_ref (6,).
        The returned array is reused by the next call.
        """
        m, sid, ds = self.model, self.site_id, self._ds
        J, JMinv, err = self._J, self._JMinv, self._err
        mujoco.mj_jacSite(m, data, J[:3], J[3:], sid)
        mujoco.mj_solveM(m, data, JMinv, J)  # rows of J M^-1
        Ja = J[:, ds]
        JMa = JMinv[:, ds]
        lam_inv = self._lam_inv
        np.matmul(JMa, Ja.T, out=lam_inv)
        lam_inv += self.reg
        mujoco.mju_cholFactor(lam_inv, 0.0)

        err[:3] = pos_ref - data.site_xpos[sid]
        mujoco.mju_mat2Quat(self._quat, data.site_xmat[sid])
        mujoco.mju_negQuat(self._quat_conj, self._quat)
        mujoco.mju_mulQuat(self._quat_err, quat_ref, self._quat_conj)
        mujoco.mju_quat2Vel(err[3:], self._quat_err, 1.0)

        qd = data.qvel[ds]
        a = acc_ref + self.kp * err + self.kd * (vel_ref - Ja @ qd)
        tau0 = self.kp_null * (self.home_qpos - data.qpos[self._qs]) - self.kd_null * qd
        # J^T Lambda a + (I - J^T Lambda J M^-1) tau0 = J^T Lambda (a - J M^-1 tau0) + tau0
        mujoco.mju_cholSolve(self._force, lam_inv, a - JMa @ tau0)
        tau = Ja.T @ self._force
        tau += tau0
        tau += data.qfrc_bias[ds]
        np.clip(tau, -self.torque_limit, self.torque_limit, out=tau)
        data.ctrl[self.act_ids] = tau
        return err


# ---------------------------------------------------------------------------------------------------
# Inverse kinematics
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class IKResult:
    """qpos: (7,) arm joints; pos_error_m, rot_error_rad: final residuals; success: both below tol."""

    qpos: np.ndarray
    pos_error_m: float
    rot_error_rad: float
    iterations: int
    success: bool


def solve_ik(
    model: mujoco.MjModel,
    target_pos: np.ndarray,
    target_quat: np.ndarray,
    q_init: np.ndarray | None = None,
    site: str = EE_SITE,
    max_iters: int = 200,
    damping: float = 1e-3,
    pos_tol: float = 1e-5,
    rot_tol: float = 1e-4,
    null_gain: float = 0.05,
    restarts: int = 4,
    seed: int = 0,
) -> IKResult:
    """Damped-least-squares IK of the arm for a site pose, on a private MjData (the caller's is untouched).

    ``dq = J^T (J J^T + damping^2 I)^-1 e + null_gain (I - J^+ J)(q_home - q)``, clipped to joint
    ranges. Starts at ``q_init`` (default home); when that fails, from ``restarts`` random
    configurations near home.

    Args:
        target_pos: (3,); target_quat: (4,) wxyz.
    """
    target_pos = np.asarray(target_pos, dtype=np.float64)
    target_quat = np.asarray(target_quat, dtype=np.float64)
    if target_pos.shape != (3,) or target_quat.shape != (4,):
        raise GtnInputError(
            "solve_ik: expected target_pos (3,), target_quat (4,); got "
            f"{target_pos.shape}, {target_quat.shape}"
        )
    target_quat = target_quat / np.linalg.norm(target_quat)
    data = mujoco.MjData(model)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    if sid < 0:
        raise GtnInputError(f"solve_ik: model has no site {site!r}")
    qadr = np.array([model.joint(j).qposadr[0] for j in ARM_JOINTS])
    dadr = np.array([model.joint(j).dofadr[0] for j in ARM_JOINTS])
    lo = np.array([model.joint(j).range[0] for j in ARM_JOINTS])
    hi = np.array([model.joint(j).range[1] for j in ARM_JOINTS])
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    quat, qc, qe = np.zeros(4), np.zeros(4), np.zeros(4)
    e = np.zeros(6)
    rng = np.random.default_rng(seed)
    starts = [HOME_QPOS.copy() if q_init is None else np.asarray(q_init, dtype=np.float64).copy()]
    starts += [np.clip(HOME_QPOS + rng.normal(0, 0.4, 7), lo, hi) for _ in range(restarts)]
    best: IKResult | None = None
    for q0 in starts:
        q = np.clip(q0, lo, hi)
        it = 0
        for it in range(max_iters):  # noqa: B007 (the count is reported)
            data.qpos[qadr] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            e[:3] = target_pos - data.site_xpos[sid]
            mujoco.mju_mat2Quat(quat, data.site_xmat[sid])
            mujoco.mju_negQuat(qc, quat)
            mujoco.mju_mulQuat(qe, target_quat, qc)
            mujoco.mju_quat2Vel(e[3:], qe, 1.0)
            pe, re = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
            if pe < pos_tol and re < rot_tol:
                break
            mujoco.mj_jacSite(model, data, jacp, jacr, sid)
            J = np.vstack([jacp[:, dadr], jacr[:, dadr]])
            JJt = J @ J.T + damping**2 * np.eye(6)
            dq = J.T @ np.linalg.solve(JJt, e)
            Jpinv = J.T @ np.linalg.inv(J @ J.T + 1e-6 * np.eye(6))
            dq += null_gain * (np.eye(7) - Jpinv @ J) @ (HOME_QPOS - q)
            q = np.clip(q + dq, lo, hi)
        result = IKResult(q.copy(), pe, re, it + 1, pe < 10 * pos_tol and re < 10 * rot_tol)
        if best is None or (result.pos_error_m + 0.1 * result.rot_error_rad) < (
            best.pos_error_m + 0.1 * best.rot_error_rad
        ):
            best = result
        if result.success:
            return result
    assert best is not None
    return best
