"""The shared cell base: a new cell written the way docs/applications.md says runs in MuJoCo, and the
layout's import paths (old and new) name the same objects."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gtn_torch.backends.application import TaskFailedError
from gtn_torch.backends.base import TaskInstance
from gtn_torch.backends.mujoco.apps.base import CellApplication
from gtn_torch.backends.mujoco.apps.mjcf import box_geom
from gtn_torch.backends.mujoco.apps.poses import pose, state_from, to_np, tool_down
from gtn_torch.backends.mujoco.apps.scripting import Waypoint
from gtn_torch.errors import GtnInputError
from gtn_torch.skills.spec import SkillSpec

# --- a toy cell: one cube on the floor, one skill that puts it on a pad -----------------------------------
PAD_POS = np.array([0.45, 0.22, 0.01])  # pad top centre
PAD_HALF = 0.05
CUBE_HALF = 0.025
HOME_QPOS = [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]
HOME_EE = np.array([0.5545, 0.0, 0.5245, 0.0, 0.70714, 0.70707, 0.0])
HOME_EE[3:] /= np.linalg.norm(HOME_EE[3:])


def held(state) -> bool:
    cube = to_np(state.object_pose("cube"))
    return bool(state.gripper > 0.5 and np.linalg.norm(cube[:3] - to_np(state.ee_pose)[:3]) < 0.05)


def on_pad(cube: np.ndarray) -> bool:
    return bool(np.all(np.abs(cube[:2] - PAD_POS[:2]) < PAD_HALF) and abs(cube[2] - PAD_POS[2] - CUBE_HALF) < 0.01)


class Toy(CellApplication):
    name = "toy"
    workpiece = "cube"

    @classmethod
    def default_params(cls):
        return {"xy_jitter_m": 0.04}

    @staticmethod
    def skill_specs():
        return {"place": SkillSpec("place", ("cube", "pad"), ("default",), 8)}

    @staticmethod
    def fixture_poses():
        return {"pad": np.array([*PAD_POS, 1.0, 0.0, 0.0, 0.0])}

    @staticmethod
    def scene_spec():
        from gtn_torch.backends.mujoco.scene import FLOOR_ASSETS_XML, FLOOR_XML, SceneSpec

        pad = box_geom("pad_geom", (0, 0, -PAD_POS[2] / 2), (PAD_HALF, PAD_HALF, PAD_POS[2] / 2), "0.3 0.5 0.3 1")
        cube = box_geom("cube_geom", (0, 0, 0), (CUBE_HALF,) * 3, "0.8 0.5 0.2 1", 'mass="0.1"')
        world = f"""{FLOOR_XML}
<body name="pad" pos="{PAD_POS[0]} {PAD_POS[1]} {PAD_POS[2]}">{pad}</body>
<body name="cube" pos="0.5 -0.1 {CUBE_HALF}"><freejoint/>{cube}</body>"""
        return SceneSpec(tool="suction", world_xml=world, graspable=("cube",), assets_xml=FLOOR_ASSETS_XML,
                         name="toy")

    @property
    def tolerances(self):
        return {"pad_half_m": PAD_HALF}

    def perceive(self, state, memory, instance):
        return {"on_pad": on_pad(to_np(state.object_pose("cube")))}

    def sample_instance(self, seed):
        rng = np.random.default_rng(seed)
        xy = np.array([0.5, -0.1]) + rng.uniform(-1, 1, 2) * self.params["xy_jitter_m"]
        cube = pose([xy[0], xy[1], CUBE_HALF + 0.0005], Rotation.identity())
        goal_cube = pose(PAD_POS + [0, 0, CUBE_HALF], Rotation.identity())
        fx = self.fixture_poses()
        return TaskInstance(
            initial=state_from(HOME_EE, 0.0, {"cube": cube, **fx}, {"on_pad": False}),
            goal=state_from(HOME_EE, 0.0, {"cube": goal_cube, **fx}, {"on_pad": True}),
            seed=int(seed),
            info={"robot_qpos": HOME_QPOS},
        )

    def is_solved(self, state, goal):
        return not held(state) and on_pad(to_np(state.object_pose("cube")))

    def is_failed(self, state, goal):
        return not self.is_solved(state, goal) and abs(float(state.object_pose("cube")[1])) > 0.5

    def next_skill(self, state, goal):
        return ("place", "default")

    def effect_reached(self, skill, branch, before, after, goal=None):
        return self.is_solved(after, after)

    def script(self, skill, branch, state, goal, v):
        cube = to_np(state.object_pose("cube"))
        r = tool_down(v.yaw())
        top = cube[2] + CUBE_HALF
        touch = pose([cube[0], cube[1], top - 0.001], r)
        place = pose(PAD_POS + [0, 0, 2 * CUBE_HALF + 0.004] + np.concatenate([v.contact(2), [0.0]]), r)
        return [
            Waypoint(pose([cube[0], cube[1], top + 0.08], r), v.t(1.5), 0.0),
            Waypoint(touch, v.t(0.8), 0.0, dwell=0.1),
            Waypoint(touch, v.t(0.3), 1.0, dwell=0.3),
            Waypoint(pose(touch[:3] + [0, 0, 0.12], r), v.t(0.8), 1.0),
            Waypoint(pose(place[:3] + [0, 0, 0.08], r), v.t(1.5), 1.0, via=v.via()),
            Waypoint(place, v.t(0.8), 1.0, dwell=0.1),
            Waypoint(place, v.t(0.3), 0.0, dwell=0.3),
            Waypoint(pose(place[:3] + [0, 0, 0.1], r), v.t(0.8), 0.0),
        ]


def test_a_new_cell_on_the_base_runs_its_expert_in_mujoco():
    app = Toy()
    be = app.make_backend()
    inst = app.sample_instance(4)
    s = be.reset(inst)
    # the base's backend reports the fixture as an object and the cell's facts
    assert np.allclose(s.objects["pad"].numpy(), app.fixture_poses()["pad"], atol=1e-9)
    assert s.facts == {"on_pad": False}
    dec = app.expert_decision(s, inst.goal)
    assert dec == ("place", "default")
    ref = app.expert_reference(*dec, s, inst.goal, np.random.default_rng(0))
    assert np.allclose(ref.poses[0].numpy(), s.ee_pose.numpy())  # the reference starts at the hand
    out = be.execute(ref)
    after = out.final_state
    assert not out.aborted
    assert app.skill_effect_reached(*dec, s, after) and after.facts["on_pad"]
    assert app.expert_decision(after, inst.goal) is None
    cube = after.objects["cube"].numpy()
    assert np.linalg.norm(cube[:2] - PAD_POS[:2]) < 0.02  # a physical outcome, not the script's intent


def test_the_base_guards_the_operator_and_the_skill_names():
    app = Toy()
    inst = app.sample_instance(0)
    lost = state_from(HOME_EE, 0.0, {"cube": pose([0.3, 0.8, CUBE_HALF], Rotation.identity()),
                                     **app.fixture_poses()})
    with pytest.raises(TaskFailedError, match=r"toy: no skill recovers the cube at \[0.3"):
        app.expert_decision(lost, inst.goal)
    with pytest.raises(GtnInputError, match="unknown skill 'lift'"):
        app.expert_reference("lift", "default", inst.initial, inst.goal)
    with pytest.raises(GtnInputError):
        app.skill_effect_reached("place", "sideways", inst.initial, inst.initial)
    with pytest.raises(GtnInputError, match="unknown keys"):
        Toy({"jitter": 0.1})
    # nominal (no rng) and varied references differ; the same rng seed gives the same reference
    a = app.expert_reference("place", "default", inst.initial, inst.goal, np.random.default_rng(1))
    b = app.expert_reference("place", "default", inst.initial, inst.goal, np.random.default_rng(1))
    n = app.expert_reference("place", "default", inst.initial, inst.goal)
    assert np.array_equal(a.poses.numpy(), b.poses.numpy())
    assert a.poses.shape != n.poses.shape or not np.allclose(a.poses.numpy(), n.poses.numpy())


def test_a_cell_must_fill_in_the_skeleton():
    class Incomplete(CellApplication):
        name = "incomplete"

        @classmethod
        def default_params(cls):
            return {}

    with pytest.raises(TypeError, match="abstract"):
        Incomplete()


def test_old_and_new_import_paths_name_the_same_objects():
    from gtn_torch.backends.mujoco.apps import assembly, base, bin_sorting, common, poses, scripting
    from gtn_torch.backends.mujoco.apps.assembly import perception as asm_perception
    from gtn_torch.backends.mujoco.apps.assembly import scene as asm_scene
    from gtn_torch.backends.mujoco.apps.bin_sorting import perception as bs_perception
    from gtn_torch.backends.mujoco.apps.bin_sorting import scene as bs_scene

    assert common.compose is poses.compose and common.state_from is poses.state_from
    assert common.Waypoint is scripting.Waypoint and common.waypoints_to_reference is scripting.waypoints_to_reference
    assert common.CellBackend is base.CellBackend and common.Variation is scripting.Variation
    assert assembly.cap_orientation is asm_perception.cap_orientation and assembly.PEG_POS is asm_scene.PEG_POS
    assert bin_sorting.pick_branch is bs_perception.pick_branch and bin_sorting.SRC_POS is bs_scene.SRC_POS
    assert issubclass(assembly.Assembly, CellApplication) and issubclass(bin_sorting.BinSorting, CellApplication)
    from gtn_torch.backends.mujoco.scene import get_scene

    for name in ("assembly", "bin_sorting"):
        assert get_scene(name).name == name  # registered from the cells' classes
