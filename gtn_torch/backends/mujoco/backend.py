"""The MuJoCo Panda cell as a ``gtn_torch.backends.base.Backend``.

``execute`` samples the Cartesian reference at the simulation time step (linear interpolation of
positions, slerp of orientations), tracks it with the operational-space controller, drives the tool
from the reference's gripper channel, then holds the final pose for ``settle_s``. The inner loop is
numpy + MuJoCo only (``mj_step1`` -> control -> ``mj_step2``).

Tools:
    suction: the command (> 0.5 = on) attaches the nearest graspable object whose geoms are within
        ``suction_distance_m`` of the cup by activating its weld with the current relative pose
        written into ``eq_data`` (no jump); switching off deactivates the weld.
    gripper: the command g in [0, 1] sets the finger target opening ``0.04 (1 - g)`` m per finger.

``State.gripper`` reports the current command (0 open / off, 1 closed / on); the measured finger
opening and the attached object are in ``tool_status()`` and in ``ExecutionOutcome.info``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import mujoco
import numpy as np
import torch

from gtn_torch.backends.base import Backend, ExecutionOutcome, ReferenceTrajectory, TaskInstance
from gtn_torch.backends.mujoco.controller import (
    DenseReference,
    OperationalSpaceController,
    OSCGains,
    densify_reference,
    solve_ik,
)
from gtn_torch.backends.mujoco.scene import (
    ARM_JOINTS,
    EE_SITE,
    FINGER_JOINTS,
    GRIPPER_ACTUATOR,
    GRIPPER_MAX_OPENING_M,
    HOME_QPOS,
    SUCTION_BODY,
    SUCTION_GEOM,
    SceneSpec,
    build_model,
    free_bodies,
    suction_weld_name,
)
from gtn_torch.errors import GtnInputError
from gtn_torch.state import Fact, State

FactFn = Callable[[mujoco.MjModel, mujoco.MjData], Mapping[str, Fact]]

_STATE_SPEC = int(mujoco.mjtState.mjSTATE_INTEGRATION) | int(mujoco.mjtState.mjSTATE_WARMSTART)


class _SuctionTool:
    """Weld-based suction; see the module docstring."""

    def __init__(self, model: mujoco.MjModel, graspable: tuple[str, ...], distance_m: float) -> None:
        self.model = model
        self.distance_m = distance_m
        self.body_id = model.body(SUCTION_BODY).id
        self.cup_geom = model.geom(SUCTION_GEOM).id
        self.names = list(graspable)
        self.eq_ids = np.array([model.equality(suction_weld_name(n)).id for n in graspable], dtype=int)
        self.obj_body = np.array([model.body(n).id for n in graspable], dtype=int)
        # Geoms of each object's subtree (a free object may have child bodies).
        self.obj_geoms = []
        for b in self.obj_body:
            bodies = {i for i in range(model.nbody) if model.body_rootid[i] == b}
            self.obj_geoms.append([g for g in range(model.ngeom) if model.geom_bodyid[g] in bodies])
        self.command = 0.0
        self.attached: int | None = None  # index into names
        self._qc = np.zeros(4)

    @property
    def attached_name(self) -> str | None:
        return None if self.attached is None else self.names[self.attached]

    def distance(self, data: mujoco.MjData, index: int) -> float:
        """Smallest distance (m) between the cup and object ``index`` (capped at 0.05)."""
        dmax = 0.05
        best = dmax
        for g in self.obj_geoms[index]:
            best = min(best, mujoco.mj_geomDistance(self.model, data, self.cup_geom, g, dmax, None))
        return best

    def apply(self, data: mujoco.MjData, command: float) -> None:
        self.command = command
        on = command > 0.5
        if on and self.attached is None:
            self._try_attach(data)
        elif not on and self.attached is not None:
            data.eq_active[self.eq_ids[self.attached]] = 0
            self.attached = None

    def _try_attach(self, data: mujoco.MjData) -> None:
        cup = data.xpos[self.body_id]
        best, best_d = None, self.distance_m
        for i, b in enumerate(self.obj_body):
            if np.sum((data.xpos[b] - cup) ** 2) > 0.09:  # > 30 cm away: skip the geometry query
                continue
            dist = self.distance(data, i)
            if dist <= best_d:
                best, best_d = i, dist
        if best is None:
            return
        # Weld data: [anchor(3), relpos(3), relquat(4), torquescale, ...]; relpose of body2 in body1.
        m, b1, b2 = self.model, self.body_id, self.obj_body[best]
        eq = self.eq_ids[best]
        R1 = data.xmat[b1].reshape(3, 3)
        m.eq_data[eq, 0:3] = 0.0
        m.eq_data[eq, 3:6] = R1.T @ (data.xpos[b2] - data.xpos[b1])
        mujoco.mju_negQuat(self._qc, data.xquat[b1])
        rel = np.zeros(4)
        mujoco.mju_mulQuat(rel, self._qc, data.xquat[b2])
        m.eq_data[eq, 6:10] = rel
        data.eq_active[eq] = 1
        self.attached = best

    def release_all(self, data: mujoco.MjData) -> None:
        data.eq_active[self.eq_ids] = 0
        self.attached = None
        self.command = 0.0

    def get_state(self) -> dict:
        return {"command": self.command, "attached": self.attached,
                "eq_data": self.model.eq_data[self.eq_ids].copy()}

    def set_state(self, state: dict) -> None:
        self.command = state["command"]
        self.attached = state["attached"]
        self.model.eq_data[self.eq_ids] = state["eq_data"]

    def status(self, data: mujoco.MjData) -> dict:
        return {"tool": "suction", "command": self.command, "attached": self.attached_name}


class _GripperTool:
    """Parallel gripper driven by the position actuator ``GRIPPER_ACTUATOR``."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.act = model.actuator(GRIPPER_ACTUATOR).id
        self.finger_qadr = np.array([model.joint(j).qposadr[0] for j in FINGER_JOINTS])
        self.command = 0.0

    def target_opening(self, command: float) -> float:
        return GRIPPER_MAX_OPENING_M * (1.0 - min(max(command, 0.0), 1.0))

    def apply(self, data: mujoco.MjData, command: float) -> None:
        self.command = command
        data.ctrl[self.act] = self.target_opening(command)

    def release_all(self, data: mujoco.MjData) -> None:
        self.apply(data, 0.0)

    def get_state(self) -> dict:
        return {"command": self.command}

    def set_state(self, state: dict) -> None:
        self.command = state["command"]

    def opening(self, data: mujoco.MjData) -> float:
        """Mean finger opening (m, per finger)."""
        return float(np.mean(data.qpos[self.finger_qadr]))

    def status(self, data: mujoco.MjData) -> dict:
        return {"tool": "gripper", "command": self.command, "opening_m": self.opening(data)}


class MujocoBackend(Backend):
    """The simulated Panda cell.

    Args:
        spec: the scene (robot, tool, world).
        fact_fn: ``fact_fn(model, data) -> {name: fact}``, the cell's "perception" of discrete facts;
            called by ``observe`` on up-to-date kinematics (after ``mj_forward``).
        control_dt: period (s) at which ``execute`` records the achieved trajectory
            (``info["trajectory"]``); rounded to a multiple of the simulation time step. The controller
            itself runs at every time step.
        settle_s: seconds the final pose is held after a reference (and after ``reset``).
        gains: controller gains.
        suction_distance_m: the cup attaches objects closer than this.
        max_joint_speed: rad/s; faster arm motion is treated as an instability and aborts.
    """

    def __init__(
        self,
        spec: SceneSpec,
        fact_fn: FactFn | None = None,
        control_dt: float = 0.02,
        settle_s: float = 0.2,
        gains: OSCGains | None = None,
        suction_distance_m: float = 0.004,
        max_joint_speed: float = 10.0,
    ) -> None:
        if not isinstance(spec, SceneSpec):
            raise GtnInputError(f"MujocoBackend: spec must be a SceneSpec, got {type(spec).__name__}")
        if not (control_dt > 0 and math.isfinite(control_dt)):
            raise GtnInputError(f"MujocoBackend: control_dt must be > 0, got {control_dt}")
        if not (settle_s >= 0 and math.isfinite(settle_s)):
            raise GtnInputError(f"MujocoBackend: settle_s must be >= 0, got {settle_s}")
        self.spec = spec
        self.model = build_model(spec)
        self.data = mujoco.MjData(self.model)
        self.fact_fn = fact_fn
        self.timestep = float(self.model.opt.timestep)
        self.record_every = max(1, round(control_dt / self.timestep))
        self.control_dt = self.record_every * self.timestep
        self.settle_s = float(settle_s)
        self.max_joint_speed = float(max_joint_speed)
        self.controller = OperationalSpaceController(self.model, gains)
        self.site_id = self.controller.site_id
        self.object_names = free_bodies(self.model)
        self._object_body = np.array([self.model.body(n).id for n in self.object_names], dtype=int)
        self._object_jnt = {n: self.model.body_jntadr[self.model.body(n).id] for n in self.object_names}
        self.tool: _SuctionTool | _GripperTool
        if spec.tool == "suction":
            self.tool = _SuctionTool(self.model, spec.graspable, suction_distance_m)
        else:
            self.tool = _GripperTool(self.model)
        self._eq_data0 = self.model.eq_data.copy()
        self._state_buf = np.zeros(mujoco.mj_stateSize(self.model, _STATE_SPEC))
        self._bad_warnings = (int(mujoco.mjtWarning.mjWARN_BADQACC),)
        self.go_home()

    # ------------------------------------------------------------------ state access

    @property
    def arm_qpos(self) -> np.ndarray:
        """(7,) arm joint angles (a copy)."""
        return self.data.qpos[self.controller._qs].copy()

    def ee_pose(self) -> np.ndarray:
        """(7,) tool-site pose ``[x, y, z, qw, qx, qy, qz]`` from the current kinematics."""
        pos, quat = self.controller.site_pose(self.data)
        if quat[0] < 0:
            quat = -quat
        return np.concatenate([pos, quat])

    def object_pose(self, name: str) -> np.ndarray:
        """(7,) world pose of free body ``name``."""
        if name not in self._object_jnt:
            raise GtnInputError(f"object_pose: no free body {name!r}; have {self.object_names}")
        b = self.model.body(name).id
        return np.concatenate([self.data.xpos[b], self.data.xquat[b]])

    def tool_status(self) -> dict:
        """``{"tool", "command", "attached" | "opening_m"}``."""
        return self.tool.status(self.data)

    def observe(self) -> State:
        d = self.data
        objects = {
            n: torch.as_tensor(np.concatenate([d.xpos[b], d.xquat[b]]), dtype=torch.float64)
            for n, b in zip(self.object_names, self._object_body)
        }
        facts = dict(self.fact_fn(self.model, d)) if self.fact_fn is not None else {}
        gripper = float(min(max(self.tool.command, 0.0), 1.0))
        return State(ee_pose=torch.as_tensor(self.ee_pose()), gripper=gripper, objects=objects, facts=facts)

    # ------------------------------------------------------------------ layout

    def go_home(self) -> None:
        """Reset the physics to the model's default layout with the arm at HOME_QPOS, tool released."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        m.eq_data[:] = self._eq_data0
        d.qpos[self.controller._qs] = HOME_QPOS
        self.tool.release_all(d)
        if isinstance(self.tool, _GripperTool):
            d.qpos[self.tool.finger_qadr] = GRIPPER_MAX_OPENING_M
        mujoco.mj_forward(m, d)

    def set_object_pose(self, name: str, pose: Any) -> None:
        """Place free body ``name`` at ``pose`` (7,) with zero velocity (kinematics refreshed)."""
        if name not in self._object_jnt:
            raise GtnInputError(f"set_object_pose: no free body {name!r}; have {self.object_names}")
        pose = np.asarray(torch.as_tensor(pose, dtype=torch.float64), dtype=np.float64)
        if pose.shape != (7,) or not np.isfinite(pose).all():
            raise GtnInputError(f"set_object_pose({name!r}): expected a finite (7,) pose, got {pose.shape}")
        j = self._object_jnt[name]
        qa, da = self.model.jnt_qposadr[j], self.model.jnt_dofadr[j]
        self.data.qpos[qa:qa + 3] = pose[:3]
        self.data.qpos[qa + 3:qa + 7] = pose[3:] / np.linalg.norm(pose[3:])
        self.data.qvel[da:da + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def set_arm_qpos(self, qpos: Any) -> None:
        """Set the arm's joints (7,) with zero velocity (kinematics refreshed)."""
        q = np.asarray(qpos, dtype=np.float64)
        if q.shape != (7,) or not np.isfinite(q).all():
            raise GtnInputError(f"set_arm_qpos: expected a finite (7,) vector, got shape {q.shape}")
        self.data.qpos[self.controller._qs] = q
        self.data.qvel[self.controller._ds] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def reset(self, instance: TaskInstance) -> State:
        """Lay out ``instance.initial``: objects at their poses (others at the model's defaults), the
        arm by IK at ``initial.ee_pose`` (or at ``instance.info["robot_qpos"]`` when given), tool set
        to ``initial.gripper``; then hold still for ``settle_s`` and observe.

        Raises:
            GtnInputError: an unknown object name, or an unreachable end-effector pose.
        """
        init = instance.initial
        for name in init.objects:
            if name not in self._object_jnt:
                raise GtnInputError(
                    f"reset: instance.initial.objects has {name!r}, which is not a free body of the scene "
                    f"(have {self.object_names})"
                )
        self.go_home()
        for name, pose in init.objects.items():
            self.set_object_pose(name, pose)
        if "robot_qpos" in instance.info:
            self.set_arm_qpos(instance.info["robot_qpos"])
        else:
            target = init.ee_pose.numpy()
            ik = solve_ik(self.model, target[:3], target[3:], seed=instance.seed)
            if not ik.success:
                raise GtnInputError(
                    f"reset: instance.initial.ee_pose {np.round(target, 4).tolist()} is not reachable "
                    f"(IK residual {ik.pos_error_m:.2e} m, {ik.rot_error_rad:.2e} rad)"
                )
            self.set_arm_qpos(ik.qpos)
        if isinstance(self.tool, _GripperTool):
            self.data.qpos[self.tool.finger_qadr] = self.tool.target_opening(init.gripper)
            mujoco.mj_forward(self.model, self.data)
        self.tool.apply(self.data, init.gripper)
        self.hold(self.settle_s)
        return self.observe()

    # ------------------------------------------------------------------ execution

    def hold(self, duration_s: float, gripper: float | None = None) -> dict:
        """Hold the current end-effector pose for ``duration_s`` (gripper command kept unless given)."""
        pose = self.ee_pose()
        g = self.tool.command if gripper is None else gripper
        n = max(1, int(round(duration_s / self.timestep)))
        ref = DenseReference(
            np.arange(n) * self.timestep, np.repeat(pose[None, :3], n, 0), np.repeat(pose[None, 3:], n, 0),
            np.zeros((n, 6)), np.zeros((n, 6)), np.full(n, g),
        )
        return self._run(ref, record=False)

    def execute(self, reference: ReferenceTrajectory) -> ExecutionOutcome:
        """Track ``reference`` (times relative to now), then hold its last pose for ``settle_s``.

        ``info`` holds ``rot_rmse_rad``, ``max_error_m``, ``trajectory`` (``times`` (K,) and
        ``robot`` (K, 8) ``[pose, gripper command]`` achieved, every ``control_dt``), ``steps``,
        ``start_offset_m`` (distance of the reference's first pose from the current pose), ``tool``
        (tool_status()) and ``abort_reason`` when aborted.
        """
        if not isinstance(reference, ReferenceTrajectory):
            raise GtnInputError(f"execute: expected a ReferenceTrajectory, got {type(reference).__name__}")
        times = reference.times.detach().cpu().double().numpy()
        poses = reference.poses.detach().cpu().double().numpy()
        grip = reference.gripper.detach().cpu().double().numpy()
        start_offset = float(np.linalg.norm(poses[0, :3] - self.data.site_xpos[self.site_id]))
        ref = densify_reference(times, poses, grip, self.timestep)
        n_track = len(ref)
        n_settle = int(round(self.settle_s / self.timestep))
        if n_settle > 0:
            ref = DenseReference(
                np.concatenate([ref.times, ref.times[-1] + self.timestep * np.arange(1, n_settle + 1)]),
                np.concatenate([ref.pos, np.repeat(ref.pos[-1:], n_settle, 0)]),
                np.concatenate([ref.quat, np.repeat(ref.quat[-1:], n_settle, 0)]),
                np.concatenate([ref.vel, np.zeros((n_settle, 6))]),
                np.concatenate([ref.acc, np.zeros((n_settle, 6))]),
                np.concatenate([ref.gripper, np.repeat(ref.gripper[-1:], n_settle)]),
            )
        run = self._run(ref, record=True)
        err = run["errors"]
        track = err[: min(n_track, run["steps"])]
        pos_e = np.linalg.norm(track[:, :3], axis=1) if len(track) else np.zeros(1)
        rot_e = np.linalg.norm(track[:, 3:], axis=1) if len(track) else np.zeros(1)
        info = {
            "rot_rmse_rad": float(np.sqrt(np.mean(rot_e**2))),
            "max_error_m": float(pos_e.max()),
            "final_error_m": float(np.linalg.norm(err[run["steps"] - 1, :3])) if run["steps"] else 0.0,
            "trajectory": {"times": run["rec_times"], "robot": run["rec_robot"]},
            "steps": run["steps"],
            "start_offset_m": start_offset,
            "tool": self.tool_status(),
        }
        if run["aborted"]:
            info["abort_reason"] = run["abort_reason"]
        return ExecutionOutcome(
            final_state=self.observe(),
            tracking_rmse_m=float(np.sqrt(np.mean(pos_e**2))),
            duration_s=run["steps"] * self.timestep,
            aborted=run["aborted"],
            info=info,
        )

    def _run(self, ref: DenseReference, record: bool) -> dict:
        """The inner loop: step1 -> control + tool -> step2 for every sample of ``ref``."""
        m, d, ctl, tool = self.model, self.data, self.controller, self.tool
        n = len(ref)
        errors = np.zeros((n, 6))
        every = self.record_every
        n_rec = (n + every - 1) // every if record else 0
        rec_times, rec_robot = np.zeros(n_rec), np.zeros((n_rec, 8))
        ds = ctl._ds
        warn0 = sum(d.warning[w].number for w in self._bad_warnings)
        aborted, reason, k = False, "", 0
        pos, quat, vel, acc, grip = ref.pos, ref.quat, ref.vel, ref.acc, ref.gripper
        t0 = d.time
        for k in range(n):
            mujoco.mj_step1(m, d)
            errors[k] = ctl.compute(d, pos[k], quat[k], vel[k], acc[k])
            tool.apply(d, grip[k])
            if record and k % every == 0:
                r = k // every
                rec_times[r] = d.time - t0
                rec_robot[r, :3] = d.site_xpos[ctl.site_id]
                mujoco.mju_mat2Quat(rec_robot[r, 3:7], d.site_xmat[ctl.site_id])
                rec_robot[r, 7] = tool.command
            mujoco.mj_step2(m, d)
            if k % 25 == 0 or k == n - 1:
                speed = np.abs(d.qvel[ds]).max()
                warn = sum(d.warning[w].number for w in self._bad_warnings)
                if not np.isfinite(d.qacc).all() or not np.isfinite(d.qpos).all() or warn > warn0:
                    aborted, reason = True, "simulation became unstable (non-finite or bad qacc)"
                elif speed > self.max_joint_speed:
                    aborted, reason = True, f"arm joint speed {speed:.1f} rad/s > {self.max_joint_speed}"
                if aborted:
                    break
        steps = k + 1 if n else 0
        mujoco.mj_forward(m, d)
        if record:
            q = rec_robot[:, 3:7]
            q *= np.where(q[:, :1] < 0, -1.0, 1.0)
            used = (steps + every - 1) // every
            rec_times, rec_robot = rec_times[:used], rec_robot[:used]
        return {"errors": errors[:steps], "steps": steps, "aborted": aborted, "abort_reason": reason,
                "rec_times": rec_times, "rec_robot": rec_robot}

    # ------------------------------------------------------------------ snapshots

    def save_state(self) -> dict:
        """Full physics state (``mj_getState``, integration + warm start), suction welds and tool state."""
        mujoco.mj_getState(self.model, self.data, self._state_buf, _STATE_SPEC)
        return {"physics": self._state_buf.copy(), "eq_data": self.model.eq_data.copy(),
                "tool": self.tool.get_state()}

    def restore_state(self, snapshot: dict) -> None:
        try:
            physics, eq_data, tool = snapshot["physics"], snapshot["eq_data"], snapshot["tool"]
        except (KeyError, TypeError):
            raise GtnInputError(
                "restore_state: expected a snapshot from MujocoBackend.save_state()"
            ) from None
        if physics.shape != self._state_buf.shape:
            raise GtnInputError(
                f"restore_state: snapshot physics has shape {physics.shape}, this model needs "
                f"{self._state_buf.shape} (a snapshot of another scene?)"
            )
        mujoco.mj_setState(self.model, self.data, physics, _STATE_SPEC)
        self.model.eq_data[:] = eq_data
        self.tool.set_state(tool)
        mujoco.mj_forward(self.model, self.data)


__all__ = ["MujocoBackend", "FactFn", "ARM_JOINTS", "EE_SITE"]
