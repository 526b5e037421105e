"""Scene building: Panda arm + tool + an application's world, merged into one MuJoCo model.

The robot (``assets/panda.xml``), the tool (``assets/tool_suction.xml`` or ``assets/tool_gripper.xml``)
and the application's MJCF fragments are merged as XML trees, so everything an application writes is
plain MJCF. The robot's base (``link0``) sits at the world origin; the world frame is the robot base
frame. Robot geoms collide with the world but not with each other (contype 2 / conaffinity 1); world
geoms should keep MuJoCo's defaults (contype 1 / conaffinity 1).

Names an application can rely on:
    ``EE_SITE`` ("ee_site"): the tool frame (suction cup face, or gripper TCP between the pads).
    ``ARM_JOINTS``, ``ARM_ACTUATORS``: the seven arm joints and their torque motors.
    ``SUCTION_BODY`` ("suction_tool"): body1 of every suction weld ``suction_weld_name(obj)``.
    ``GRIPPER_ACTUATOR`` ("gripper"): finger position actuator (ctrl = opening per finger, metres).
    ``HOME_QPOS``: (7,) the home arm configuration (Menagerie's "home" keyframe).

Scene registry (used by ``python -m gtn_torch.backends.mujoco.render --scene NAME``):
    ``register_scene(name, factory)`` with ``factory() -> SceneSpec``; ``get_scene(name)``;
    ``scene_names()``. Applications register theirs when ``gtn_torch.backends.mujoco.apps`` is
    imported.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.resources
import os
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np

from gtn_torch.errors import GtnInputError

EE_SITE = "ee_site"
ee_site_name = EE_SITE  # alias named in the project brief
FLANGE_SITE = "flange"
ARM_JOINTS: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 8))
ARM_ACTUATORS: tuple[str, ...] = tuple(f"torque{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, ...] = ("finger_joint1", "finger_joint2")
SUCTION_BODY = "suction_tool"
SUCTION_GEOM = "suction_cup"
GRIPPER_ACTUATOR = "gripper"
GRIPPER_MAX_OPENING_M = 0.04  # per finger
HOME_QPOS = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])
TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
TOOLS = ("suction", "gripper")
MENAGERIE_ENV = "MUJOCO_MENAGERIE_PATH"  # root of a local mujoco_menagerie checkout (for meshes=True)

# A ground plane and a checker texture an application may put into its world (not added by default:
# tables and bins are the application's business).
FLOOR_ASSETS_XML = """
<texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.8" rgb2="0.72 0.72 0.7"
    width="256" height="256"/>
<material name="floor_mat" texture="grid" texrepeat="8 8" reflectance="0.05"/>
"""
# the floor, and a camera looking from the front (+x) over the work area down at the robot
FLOOR_XML = (
    '<geom name="floor" type="plane" size="3 3 0.05" material="floor_mat"/>'
    '<camera name="front" pos="1.45 0 1.25" xyaxes="0 1 0 -1 0 0.85" fovy="45"/>'
)


def suction_weld_name(obj: str) -> str:
    """Name of the (inactive at start) weld equality that holds ``obj`` to the suction cup."""
    return f"suction_{obj}"


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Everything needed to build a scene.

    Attributes:
        tool: "suction" or "gripper".
        world_xml: MJCF fragment placed inside ``<worldbody>``: tables, bins, fixtures, cameras,
            lights and free objects (each a ``<body name=...>`` with a ``<freejoint/>`` and geoms).
        graspable: body names of free objects the tool can hold; for the suction tool a weld
            equality ``suction_weld_name(name)`` is created for each.
        assets_xml: extra ``<asset>`` content (textures, materials, meshes).
        options: ``<option>`` attributes, e.g. ``{"timestep": 0.002, "impratio": 10,
            "noslip_iterations": 5}``; values are written with ``str`` (sequences space-joined).
        name: model name (shows in renders and error messages).
        extra_xml: further top-level MJCF sections (``<contact>``, ``<equality>``, ``<sensor>``...)
            as one fragment; merged into the model's sections of the same tag.
        meshes: add Menagerie's visual meshes to the robot (needs a local Menagerie copy at
            ``$MUJOCO_MENAGERIE_PATH``); collision stays primitive (moved to geom group 3), so the
            physics is the same as without meshes.
    """

    tool: Literal["suction", "gripper"]
    world_xml: str = ""
    graspable: tuple[str, ...] = ()
    assets_xml: str = ""
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    name: str = "panda_scene"
    extra_xml: str = ""
    meshes: bool = False

    def __post_init__(self) -> None:
        if self.tool not in TOOLS:
            raise GtnInputError(f"SceneSpec.tool: expected one of {TOOLS}, got {self.tool!r}")
        if isinstance(self.graspable, str):
            raise GtnInputError(
                f"SceneSpec.graspable: expected a tuple of body names, got the string {self.graspable!r}"
            )
        object.__setattr__(self, "graspable", tuple(str(g) for g in self.graspable))
        object.__setattr__(self, "options", dict(self.options))


def _asset_text(name: str) -> str:
    return importlib.resources.files("gtn_torch.backends.mujoco").joinpath("assets", name).read_text()


def _parse_fragment(text: str, wrapper: str, field: str) -> ET.Element:
    try:
        return ET.fromstring(f"<{wrapper}>{text}</{wrapper}>")
    except ET.ParseError as err:
        raise GtnInputError(f"SceneSpec.{field}: not well-formed MJCF ({err})") from None


def _section(root: ET.Element, tag: str) -> ET.Element:
    """The model's top-level section ``tag``, created (after <worldbody>) if absent."""
    found = root.find(tag)
    if found is None:
        found = ET.SubElement(root, tag)
    return found


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple | np.ndarray):
        return " ".join(str(v) for v in value)
    return str(value)


def menagerie_panda_dir() -> Path | None:
    """``$MUJOCO_MENAGERIE_PATH/franka_emika_panda`` when it holds a panda.xml, else None."""
    root = os.environ.get(MENAGERIE_ENV)
    if not root:
        return None
    path = Path(root).expanduser() / "franka_emika_panda"
    return path if (path / "panda.xml").is_file() else None


def _add_menagerie_visuals(root: ET.Element, tool: str) -> None:
    """Copy Menagerie's visual mesh geoms onto the robot's bodies (same body frames); hide primitives."""
    mdir = menagerie_panda_dir()
    if mdir is None:
        raise GtnInputError(
            f"SceneSpec.meshes=True needs a local MuJoCo Menagerie copy: set ${MENAGERIE_ENV} to a "
            "mujoco_menagerie checkout containing franka_emika_panda/panda.xml "
            f"(got {os.environ.get(MENAGERIE_ENV)!r})"
        )
    mroot = ET.parse(mdir / "panda.xml").getroot()
    compiler = mroot.find("compiler")
    meshdir = mdir / (compiler.get("meshdir", "") if compiler is not None else "")
    asset = _section(root, "asset")
    for mesh in mroot.iter("mesh"):
        file = mesh.get("file")
        if file is None:
            continue
        name = mesh.get("name") or Path(file).stem
        ET.SubElement(asset, "mesh", name=f"mng_{name}", file=str((meshdir / file).resolve()))
    for mat in mroot.find("asset").iter("material") if mroot.find("asset") is not None else []:
        ET.SubElement(asset, "material", name=f"mng_{mat.get('name')}", rgba=mat.get("rgba", "1 1 1 1"))
    bodies = [f"link{i}" for i in range(8)]
    if tool == "gripper":
        bodies += ["hand", "left_finger", "right_finger"]
    for name in bodies:
        src = mroot.find(f".//body[@name='{name}']")
        dst = root.find(f".//body[@name='{name}']")
        if src is None or dst is None:
            continue
        visuals = [g for g in src.findall("geom") if g.get("class") == "visual" and g.get("mesh")]
        if visuals:
            for geom in dst.findall("geom"):  # primitives stay for collision, hidden by default
                geom.set("group", "3")
        for geom in visuals:
            attrs = {"type": "mesh", "mesh": f"mng_{geom.get('mesh')}", "contype": "0", "conaffinity": "0",
                     "group": "2", "density": "0"}
            if geom.get("material"):
                attrs["material"] = f"mng_{geom.get('material')}"
            for key in ("pos", "quat"):
                if geom.get(key):
                    attrs[key] = geom.get(key)
            ET.SubElement(dst, "geom", attrs)


def build_xml(spec: SceneSpec) -> str:
    """The merged MJCF document for ``spec`` (robot + tool + world) as a string."""
    if not isinstance(spec, SceneSpec):
        raise GtnInputError(f"build_xml: expected a SceneSpec, got {type(spec).__name__}")
    root = ET.fromstring(_asset_text("panda.xml"))
    root.set("model", spec.name)
    tool = ET.fromstring(_asset_text(f"tool_{spec.tool}.xml"))

    # Tool body under the flange; tool's other sections appended to the model's.
    flange = root.find(".//body[@name='link8']")
    assert flange is not None, "assets/panda.xml lost its link8 body"
    for body in tool.find("worldbody"):
        flange.append(copy.deepcopy(body))
    for section in tool:
        if section.tag == "worldbody":
            continue
        target = _section(root, section.tag)
        for child in section:
            target.append(copy.deepcopy(child))

    if spec.meshes:
        _add_menagerie_visuals(root, spec.tool)

    # Options.
    option = _section(root, "option")
    for key, value in spec.options.items():
        option.set(str(key), _fmt(value))

    # Assets, world, extra sections.
    asset = _section(root, "asset")
    for child in _parse_fragment(spec.assets_xml, "asset", "assets_xml"):
        asset.append(child)
    worldbody = root.find("worldbody")
    for child in _parse_fragment(spec.world_xml, "worldbody", "world_xml"):
        worldbody.append(child)
    for section in _parse_fragment(spec.extra_xml, "mujoco", "extra_xml"):
        target = _section(root, section.tag)
        for child in section:
            target.append(child)

    # Suction welds: one per graspable object, inactive; the backend fills eq_data when it grasps.
    if spec.tool == "suction" and spec.graspable:
        equality = _section(root, "equality")
        for obj in spec.graspable:
            ET.SubElement(
                equality,
                "weld",
                name=suction_weld_name(obj),
                body1=SUCTION_BODY,
                body2=obj,
                active="false",
                solref="0.01 1",
            )
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def build_model(spec: SceneSpec) -> mujoco.MjModel:
    """Compile ``spec`` into a ``mujoco.MjModel``.

    Raises:
        GtnInputError: the XML does not compile, or a graspable name is not a free body.
    """
    xml = build_xml(spec)
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as err:
        raise GtnInputError(f"SceneSpec {spec.name!r} does not compile: {err}") from None
    for obj in spec.graspable:
        body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, obj)
        if body_id < 0:
            raise GtnInputError(f"SceneSpec.graspable: no body named {obj!r} in world_xml")
        jnt = model.body_jntadr[body_id]
        if model.body_jntnum[body_id] != 1 or model.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
            raise GtnInputError(f"SceneSpec.graspable: body {obj!r} must have exactly one <freejoint/>")
    return model


def robot_xml(tool: Literal["suction", "gripper"]) -> str:
    """MJCF of the robot with ``tool`` and an empty world (the model the torch kinematics uses)."""
    return build_xml(SceneSpec(tool=tool, name=f"panda_{tool}"))


def free_bodies(model: mujoco.MjModel) -> list[str]:
    """Names of all bodies with a free joint, in body order."""
    names = []
    for b in range(model.nbody):
        if model.body_jntnum[b] == 1 and model.jnt_type[model.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE:
            names.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b))
    return names


# ---------------------------------------------------------------------------------------------------
# Scene registry
# ---------------------------------------------------------------------------------------------------

_SCENES: dict[str, Callable[[], SceneSpec]] = {}


def register_scene(name: str, factory: Callable[[], SceneSpec]) -> None:
    """Register ``factory() -> SceneSpec`` under ``name`` (re-registering replaces it)."""
    if not callable(factory):
        raise GtnInputError(f"register_scene: factory for {name!r} must be callable, got {factory!r}")
    _SCENES[str(name)] = factory


def scene_names() -> list[str]:
    """Registered scene names (sorted)."""
    return sorted(_SCENES)


def get_scene(name: str) -> SceneSpec:
    """The SceneSpec registered under ``name``."""
    try:
        factory = _SCENES[name]
    except KeyError:
        raise GtnInputError(f"no scene named {name!r}; registered: {scene_names()}") from None
    return factory()


def bare_scene(tool: Literal["suction", "gripper"] = "suction") -> SceneSpec:
    """The robot with ``tool`` on a floor, with one 5 cm graspable box in front of it."""
    world = (
        FLOOR_XML
        + """
<body name="box" pos="0.5 0 0.025">
  <freejoint/>
  <geom type="box" size="0.025 0.025 0.025" mass="0.1" rgba="0.85 0.45 0.15 1" friction="1 0.01 0.001"/>
</body>
"""
    )
    return SceneSpec(tool=tool, world_xml=world, graspable=("box",), assets_xml=FLOOR_ASSETS_XML,
                     name=f"bare_{tool}")


register_scene("bare_suction", lambda: bare_scene("suction"))
register_scene("bare_gripper", lambda: bare_scene("gripper"))
