"""MuJoCo Panda: torch kinematics vs MuJoCo, controller tracking, tools (physical outcomes), snapshots,
observation contract, rendering."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from gtn_torch.backends.base import ReferenceTrajectory, TaskInstance
from gtn_torch.backends.mujoco import scene as S
from gtn_torch.backends.mujoco.backend import MujocoBackend
from gtn_torch.backends.mujoco.controller import quat_mul_np
from gtn_torch.backends.mujoco.kinematics import PandaKinematics
from gtn_torch.errors import GtnInputError
from gtn_torch.state import State

# Measured (2 cores, kp 1500): 25 cm + 0.5 rad min-jerk move in 2 s tracked at 0.41 mm / 0.14 deg RMS.
TRACK_POS_RMSE_BOUND_M = 1.5e-3
TRACK_ROT_RMSE_BOUND_DEG = 1.0


def min_jerk_reference(p0, p1, q0, T, gripper=0.0, rot_axis=None, rot_angle=0.0, n=101):
    """A min-jerk straight line p0 -> p1 and rotation about a world axis, as a ReferenceTrajectory."""
    ts = np.linspace(0.0, T, n)
    s = ts / T
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    pos = np.asarray(p0) + mj[:, None] * (np.asarray(p1) - np.asarray(p0))
    quats = np.repeat(np.asarray(q0)[None], n, 0)
    if rot_axis is not None:
        ang = rot_angle * mj
        dq = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * np.asarray(rot_axis)], 1)
        quats = quat_mul_np(dq, quats)
    g = np.broadcast_to(np.asarray(gripper, dtype=float), (n,)).copy()
    poses = torch.tensor(np.concatenate([pos, quats], 1))
    return ReferenceTrajectory(torch.tensor(ts), poses, torch.tensor(g))


def hold_reference(pose, T, gripper):
    pose = np.asarray(pose)
    return min_jerk_reference(pose[:3], pose[:3], pose[3:], T, gripper=gripper, n=3)


@pytest.fixture(scope="module")
def suction_backend():
    return MujocoBackend(S.bare_scene("suction"))


@pytest.fixture(scope="module")
def gripper_backend():
    return MujocoBackend(S.bare_scene("gripper"))


# --------------------------------------------------------------------------- kinematics


@pytest.mark.parametrize("tool", ["suction", "gripper"])
def test_torch_fk_matches_mujoco_site(tool):
    kin = PandaKinematics(tool)
    model = S.build_model(S.SceneSpec(tool=tool))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    lo, hi = model.jnt_range[:7, 0], model.jnt_range[:7, 1]
    Q = rng.uniform(lo, hi, size=(40, 7))
    poses = kin.forward(torch.tensor(Q)).numpy()
    jac = kin.jacobian(torch.tensor(Q)).numpy()
    sid = model.site(S.EE_SITE).id
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for i in range(len(Q)):
        data.qpos[:7] = Q[i]
        mujoco.mj_forward(model, data)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.site_xmat[sid])
        quat *= np.sign(quat[0]) or 1.0
        np.testing.assert_allclose(poses[i, :3], data.site_xpos[sid], atol=1e-6, rtol=0)
        np.testing.assert_allclose(poses[i, 3:], quat, atol=1e-6, rtol=0)
        mujoco.mj_jacSite(model, data, jp, jr, sid)
        np.testing.assert_allclose(jac[i], np.vstack([jp[:, :7], jr[:, :7]]), atol=1e-6, rtol=0)
    assert kin.forward(torch.zeros(2, 3, 7)).shape == (2, 3, 7)
    with pytest.raises(GtnInputError, match=r"\(\.\.\., 7\)"):
        kin.forward(torch.zeros(3, 6))


# --------------------------------------------------------------------------- control


def test_controller_tracks_min_jerk_reference(suction_backend):
    b = suction_backend
    b.go_home()
    start = b.ee_pose()
    ref = min_jerk_reference(start[:3], start[:3] + [-0.1, 0.2, -0.15], start[3:], 2.0,
                             rot_axis=[1.0, 0.0, 0.0], rot_angle=0.5)
    out = b.execute(ref)
    assert not out.aborted
    # Independent check: achieved samples (recorded every control_dt) vs the reference knots
    # interpolated at the same times (a min-jerk curve sampled finely, so linear interpolation suffices).
    traj = out.info["trajectory"]
    t, robot = traj["times"], traj["robot"]
    inside = t <= float(ref.times[-1])
    t, robot = t[inside], robot[inside]
    knots = ref.poses.numpy()
    ref_pos = np.stack([np.interp(t, ref.times.numpy(), knots[:, i]) for i in range(3)], 1)
    pos_rmse = np.sqrt(np.mean(np.sum((robot[:, :3] - ref_pos) ** 2, 1)))
    assert pos_rmse < TRACK_POS_RMSE_BOUND_M, pos_rmse
    assert out.tracking_rmse_m < TRACK_POS_RMSE_BOUND_M
    assert np.degrees(out.info["rot_rmse_rad"]) < TRACK_ROT_RMSE_BOUND_DEG
    # Final orientation vs the reference's final orientation (angle between quaternions).
    final = out.final_state.ee_pose.numpy()
    angle = 2 * np.arccos(min(1.0, abs(float(final[3:] @ knots[-1, 3:]))))
    assert np.degrees(angle) < TRACK_ROT_RMSE_BOUND_DEG
    assert np.linalg.norm(final[:3] - knots[-1, :3]) < 1e-3


def test_reset_places_robot_by_ik_and_objects(suction_backend):
    b = suction_backend
    b.go_home()
    home = b.ee_pose()
    target = home.copy()
    target[:3] += [0.05, -0.1, -0.1]
    box = np.array([0.45, 0.1, 0.025, 1.0, 0.0, 0.0, 0.0])
    goal = State(ee_pose=target)
    state = b.reset(TaskInstance(initial=State(ee_pose=target, objects={"box": box}), goal=goal, seed=0))
    # Torch FK of the arm joints is an independent check of where the IK put the arm.
    fk = PandaKinematics("suction").forward(torch.tensor(b.arm_qpos)).numpy()
    assert np.linalg.norm(fk[:3] - target[:3]) < 2e-3
    assert np.linalg.norm(state.ee_pose.numpy()[:3] - target[:3]) < 2e-3
    np.testing.assert_allclose(state.objects["box"].numpy()[:3], box[:3], atol=2e-3)
    with pytest.raises(GtnInputError, match="not a free body"):
        b.reset(TaskInstance(initial=State(ee_pose=target, objects={"nope": box}), goal=goal, seed=0))
    far = target.copy()
    far[:3] = [2.0, 0.0, 0.5]
    with pytest.raises(GtnInputError, match="not reachable"):
        b.reset(TaskInstance(initial=State(ee_pose=far), goal=State(ee_pose=far), seed=0))


# --------------------------------------------------------------------------- tools


def _approach_box(b, top_offset):
    """Go from home to just above the box's grasp point; returns (grasp pose, box pose)."""
    b.go_home()
    s = b.observe()
    q = s.ee_pose.numpy()[3:]
    box = s.objects["box"].numpy()
    grasp = np.concatenate([box[:3] + [0, 0, top_offset], q])
    above = grasp[:3] + [0, 0, 0.1]
    assert not b.execute(min_jerk_reference(s.ee_pose.numpy()[:3], above, q, 1.5)).aborted
    assert not b.execute(min_jerk_reference(above, grasp[:3], q, 1.0)).aborted
    return grasp, box


def test_suction_lifts_and_releases_box(suction_backend):
    b = suction_backend
    grasp, box = _approach_box(b, top_offset=0.025 - 0.001)  # cup face 1 mm into the box's top face
    out = b.execute(hold_reference(grasp, 0.3, gripper=1.0))
    assert out.info["tool"]["attached"] == "box"
    lifted = grasp.copy()
    lifted[2] += 0.2
    out = b.execute(min_jerk_reference(grasp[:3], lifted[:3], grasp[3:], 1.5, gripper=1.0))
    z = out.final_state.objects["box"][2].item()
    assert z > box[2] + 0.19, z  # carried up with the cup
    assert out.final_state.gripper == 1.0
    out = b.execute(hold_reference(lifted, 1.0, gripper=0.0))
    assert out.info["tool"]["attached"] is None
    assert out.final_state.objects["box"][2].item() < box[2] + 0.01  # fell back to the floor


def test_suction_does_not_attach_from_afar(suction_backend):
    b = suction_backend
    grasp, box = _approach_box(b, top_offset=0.025 + 0.02)  # 2 cm above the top face
    out = b.execute(hold_reference(grasp, 0.3, gripper=1.0))
    assert out.info["tool"]["attached"] is None
    lifted = grasp.copy()
    lifted[2] += 0.1
    out = b.execute(min_jerk_reference(grasp[:3], lifted[:3], grasp[3:], 1.0, gripper=1.0))
    assert out.final_state.objects["box"][2].item() < box[2] + 1e-3


def test_gripper_grasps_and_lifts_box(gripper_backend):
    b = gripper_backend
    grasp, box = _approach_box(b, top_offset=0.0)  # TCP at the box centre, fingers open around it
    out = b.execute(hold_reference(grasp, 0.6, gripper=1.0))
    # Fingers stopped by the 5 cm box: pad faces 1.5 mm inside the finger frames, so ~0.0235 m each.
    assert 0.020 < out.info["tool"]["opening_m"] < 0.026
    lifted = grasp.copy()
    lifted[2] += 0.2
    out = b.execute(min_jerk_reference(grasp[:3], lifted[:3], grasp[3:], 1.5, gripper=1.0))
    z = out.final_state.objects["box"][2].item()
    assert z > box[2] + 0.18, z
    out = b.execute(hold_reference(lifted, 1.0, gripper=0.0))
    assert out.final_state.objects["box"][2].item() < box[2] + 0.01


# --------------------------------------------------------------------------- snapshots, observation


@pytest.mark.parametrize("tool", ["suction", "gripper"])
def test_save_restore_reproduces_trajectory(tool, suction_backend, gripper_backend):
    b = suction_backend if tool == "suction" else gripper_backend
    grasp, _ = _approach_box(b, top_offset=(0.024 if tool == "suction" else 0.0))
    snap = b.save_state()
    lifted = grasp.copy()
    lifted[2] += 0.15
    ref = min_jerk_reference(grasp[:3], lifted[:3], grasp[3:], 1.2, gripper=[0.0] * 20 + [1.0] * 81)
    first = b.execute(ref)
    b.restore_state(snap)
    second = b.execute(ref)
    np.testing.assert_array_equal(first.info["trajectory"]["robot"], second.info["trajectory"]["robot"])
    for name in first.final_state.objects:
        assert torch.equal(first.final_state.objects[name], second.final_state.objects[name])
    assert first.info["tool"] == second.info["tool"]
    with pytest.raises(GtnInputError, match="save_state"):
        b.restore_state({"physics": 1})


def test_observe_contract(gripper_backend):
    b = gripper_backend
    b.go_home()
    s = b.observe()
    assert s.ee_pose.shape == (7,) and s.ee_pose.dtype == torch.float64
    assert abs(s.ee_pose[3:].norm().item() - 1.0) < 1e-9 and s.ee_pose[3] >= 0
    assert set(s.objects) == {"box"}
    for pose in s.objects.values():
        assert pose.shape == (7,) and abs(pose[3:].norm().item() - 1.0) < 1e-9
    assert 0.0 <= s.gripper <= 1.0
    assert s.facts == {}
    def facts(model, data):
        return {"box_on_floor": bool(data.body("box").xpos[2] < 0.03)}

    fb = MujocoBackend(S.bare_scene("suction"), fact_fn=facts)
    assert fb.observe().facts == {"box_on_floor": True}


def test_scene_spec_validation():
    with pytest.raises(GtnInputError, match="tool"):
        S.SceneSpec(tool="hammer")
    with pytest.raises(GtnInputError, match="freejoint"):
        S.build_model(S.SceneSpec(tool="suction", world_xml='<body name="fixed"><geom size="0.1"/></body>',
                                  graspable=("fixed",)))
    with pytest.raises(GtnInputError, match="world_xml"):
        S.build_model(S.SceneSpec(tool="suction", world_xml="<body name='x'>"))
    m = S.build_model(S.SceneSpec(tool="suction", options={"timestep": 0.001, "impratio": 10}))
    assert m.opt.timestep == 0.001 and m.opt.impratio == 10
    # Arm limits as published: Panda torque limits on the motors.
    np.testing.assert_array_equal(m.actuator_ctrlrange[:7, 1], S.TORQUE_LIMITS)


# --------------------------------------------------------------------------- rendering


def test_snapshot_writes_png(tmp_path, suction_backend):
    from PIL import Image

    from gtn_torch.backends.mujoco import render

    try:
        image = render.snapshot(suction_backend, tmp_path / "s.png", width=160, height=120)
    except render.RenderUnavailableError as err:
        pytest.skip(f"no OpenGL backend for offscreen rendering: {err}")
    assert image.shape == (120, 160, 3)
    with Image.open(tmp_path / "s.png") as img:
        assert img.size == (160, 120)
    assert image.std() > 1.0  # not a blank frame


def test_record_needs_imageio_or_writes_video(tmp_path, suction_backend):
    import importlib.util

    from gtn_torch.backends.mujoco import render

    b = suction_backend
    b.go_home()
    start = b.ee_pose()
    ref = min_jerk_reference(start[:3], start[:3] + [0.0, 0.05, 0.0], start[3:], 0.3)
    if importlib.util.find_spec("imageio") is None or importlib.util.find_spec("imageio_ffmpeg") is None:
        with pytest.raises(render.RenderUnavailableError, match="imageio-ffmpeg"):
            render.record(b, ref, tmp_path / "v.mp4")
        return
    try:
        out = render.record(b, ref, tmp_path / "v.mp4", width=160, height=120)
    except render.RenderUnavailableError as err:
        pytest.skip(f"no OpenGL backend for offscreen rendering: {err}")
    assert (tmp_path / "v.mp4").stat().st_size > 0 and not out.aborted
    np.testing.assert_allclose(b.ee_pose()[:3], start[:3] + [0.0, 0.05, 0.0], atol=2e-3)


# --------------------------------------------------------------------------- optional Menagerie meshes

_TETRA_OBJ = "v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def test_menagerie_meshes_are_visual_only(tmp_path, monkeypatch):
    # A miniature stand-in for a Menagerie checkout: same layout, one tetrahedron per link.
    panda = tmp_path / "franka_emika_panda"
    (panda / "assets").mkdir(parents=True)
    bodies = [f"link{i}" for i in range(8)] + ["hand"]
    for name in bodies:
        (panda / "assets" / f"{name}.obj").write_text(_TETRA_OBJ)
    nested = "".join(f'<body name="{n}"><geom mesh="{n}" class="visual" material="white"/>' for n in bodies)
    (panda / "panda.xml").write_text(
        '<mujoco><compiler meshdir="assets"/><asset><material name="white" rgba="1 1 1 1"/>'
        + "".join(f'<mesh file="{n}.obj"/>' for n in bodies)
        + f"</asset><worldbody>{nested}{'</body>' * len(bodies)}</worldbody></mujoco>"
    )
    monkeypatch.delenv(S.MENAGERIE_ENV, raising=False)
    with pytest.raises(GtnInputError, match=S.MENAGERIE_ENV):
        S.build_model(S.SceneSpec(tool="gripper", meshes=True))
    monkeypatch.setenv(S.MENAGERIE_ENV, str(tmp_path))
    plain = S.build_model(S.SceneSpec(tool="gripper"))
    meshed = S.build_model(S.SceneSpec(tool="gripper", meshes=True))
    mesh_geoms = np.flatnonzero(meshed.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    assert len(mesh_geoms) == len(bodies)
    assert np.all(meshed.geom_contype[mesh_geoms] == 0) and np.all(meshed.geom_conaffinity[mesh_geoms] == 0)
    # Same kinematics and inertia: meshes are massless visuals.
    np.testing.assert_allclose(meshed.body_mass, plain.body_mass)
    d0, d1 = mujoco.MjData(plain), mujoco.MjData(meshed)
    d0.qpos[:7] = d1.qpos[:7] = S.HOME_QPOS
    mujoco.mj_forward(plain, d0)
    mujoco.mj_forward(meshed, d1)
    np.testing.assert_allclose(d1.site(S.EE_SITE).xpos, d0.site(S.EE_SITE).xpos, atol=1e-12)


def test_record_chunks_execution_into_frames(tmp_path, monkeypatch, suction_backend):
    """record() with a stand-in video writer: one frame per 1/fps of simulated time, motion completed."""
    import sys
    import types

    from gtn_torch.backends.mujoco import render

    frames = []

    class Writer:
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def append_data(self, image):
            frames.append(image.shape)

    v2 = types.ModuleType("imageio.v2")
    v2.get_writer = lambda path, fps: Writer()
    imageio = types.ModuleType("imageio")
    imageio.v2 = v2
    monkeypatch.setitem(sys.modules, "imageio", imageio)
    monkeypatch.setitem(sys.modules, "imageio.v2", v2)
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", types.ModuleType("imageio_ffmpeg"))
    b = suction_backend
    b.go_home()
    start = b.ee_pose()
    ref = min_jerk_reference(start[:3], start[:3] + [0.0, 0.08, 0.0], start[3:], 1.0)
    try:
        out = render.record(b, ref, tmp_path / "v.mp4", width=64, height=48, fps=10)
    except render.RenderUnavailableError as err:
        pytest.skip(f"no OpenGL backend for offscreen rendering: {err}")
    assert not out.aborted
    n_settle = round(b.settle_s * 10)
    assert len(frames) == 1 + 10 + n_settle and set(frames) == {(48, 64, 3)}
    np.testing.assert_allclose(b.ee_pose()[:3], start[:3] + [0.0, 0.08, 0.0], atol=1e-3)
    assert out.tracking_rmse_m < TRACK_POS_RMSE_BOUND_M
