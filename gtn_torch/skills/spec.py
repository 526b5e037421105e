"""What a skill is, independent of how it is modelled or executed."""

from __future__ import annotations

import dataclasses
import json

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.symmetry import SYMMETRY_GROUPS


@dataclasses.dataclass(frozen=True)
class SkillSpec:
    """A skill ``a`` with its objects ``O_a`` and branches ``B_a``.

    The task-parameter frames of the skill are, in this fixed order, the robot's end-effector pose at
    the start of the execution, the poses of ``objects`` in the initial state, then the **goal** poses
    of ``goal_objects`` (for skills whose motion depends on where the task wants an object, e.g.
    placing a box in its row slot).

    Attributes:
        name: unique skill name, e.g. ``"pick_bin"``.
        objects: names of the objects the skill acts on (``O_a``); their initial poses are frames 1..P-1.
        branches: branch names (``B_a``), e.g. ``("centre", "wall_xp", ...)``; at least one.
        components_per_branch: length of each branch's left-to-right chain of HSMM components.
        goal_objects: objects whose pose in the task's goal state is a frame too (after ``objects``).
        object_symmetries: optional ``(object, symmetry)`` pairs for objects whose pose is only defined
            up to a rotation group (``"cube"``: the 24 rotations of a cube; ``"square_z"``: the 4
            quarter turns about the local z axis). Their frames are canonicalised (the equivalent
            orientation closest to the world axes) before learning and retrieval, so two demos of the
            same grasp see the same local frame (see ``gtn_torch.skills.library``).
        frame_symmetries: ``(object, symmetry)`` pairs that replace ``object_symmetries`` for this skill's
            frames only, where the skill's motion is invariant under more than the object is: a pick
            grasps a square cap across its sides whichever end its opening is (``"square_prism"``),
            while the features (and other skills) keep telling the ends apart.
        context_objects: objects the choice of branch depends on but the motion does not (a pick's branch
            on where the part stands on its fixture): the branch feature's frames after ``objects``, not
            frames of the skill model (each frame of the model must be matched by the demonstrations'
            variation; a fixture the motion ignores only adds spread).
        symmetry_reference: optional object (of ``objects``, without a symmetry) whose axes take the world
            axes' place when this skill's symmetric frames are canonicalised: the equivalent orientation
            nearest that frame is chosen, so the object's pose relative to it (a cap's turn relative to
            the peg it goes onto) is one continuous quantity within +-45 deg instead of jumping by 90 deg
            where the world-nearest choice flips.
    """

    name: str
    objects: tuple[str, ...]
    branches: tuple[str, ...] = ("default",)
    components_per_branch: int = 6
    object_symmetries: tuple[tuple[str, str], ...] = ()
    goal_objects: tuple[str, ...] = ()
    frame_symmetries: tuple[tuple[str, str], ...] = ()
    context_objects: tuple[str, ...] = ()
    symmetry_reference: str | None = None

    def __post_init__(self) -> None:
        if not self.branches:
            raise GtnInputError(f"skill {self.name!r}: needs at least one branch")
        if len(set(self.branches)) != len(self.branches):
            raise GtnInputError(f"skill {self.name!r}: duplicate branch names {self.branches}")
        if self.components_per_branch < 1:
            raise GtnInputError(f"skill {self.name!r}: components_per_branch must be >= 1")
        object.__setattr__(self, "objects", tuple(self.objects))
        object.__setattr__(self, "branches", tuple(self.branches))
        object.__setattr__(self, "goal_objects", tuple(self.goal_objects))
        object.__setattr__(self, "context_objects", tuple(self.context_objects))
        repeated = sorted(set(self.objects) & set(self.context_objects))
        if repeated or len(set(self.context_objects)) != len(self.context_objects):
            raise GtnInputError(
                f"skill {self.name!r}: context_objects {list(self.context_objects)} must be distinct and not "
                f"among objects {list(self.objects)}"
            )
        for field in ("object_symmetries", "frame_symmetries"):
            sym = tuple((str(o), str(g)) for o, g in getattr(self, field))
            for o, g in sym:
                if o not in self.objects or g not in SYMMETRY_GROUPS:
                    raise GtnInputError(
                        f"skill {self.name!r}: {field} entry ({o!r}, {g!r}) needs an object of "
                        f"{list(self.objects)} and a symmetry of {list(SYMMETRY_GROUPS)}"
                    )
            object.__setattr__(self, field, sym)
        ref = self.symmetry_reference
        if ref is not None and (ref not in self.objects or ref in self.frame_symmetry_of):
            raise GtnInputError(
                f"skill {self.name!r}: symmetry_reference {ref!r} must be one of objects {list(self.objects)} "
                f"without a symmetry"
            )

    @property
    def frame_symmetry_of(self) -> dict[str, str]:
        """object -> the symmetry its frame is canonicalised with in this skill (frame_symmetries over
        object_symmetries)."""
        return {**dict(self.object_symmetries), **dict(self.frame_symmetries)}

    @property
    def branch_objects(self) -> tuple[str, ...]:
        """The branch feature's objects: ``objects`` then ``context_objects``."""
        return self.objects + self.context_objects

    @property
    def n_frames(self) -> int:
        return 1 + len(self.objects) + len(self.goal_objects)

    def to_json(self) -> dict:
        """Every field as JSON values (tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_json(cls, data: dict) -> SkillSpec:
        """Inverse of :meth:`to_json`; raises GtnInputError for unknown or missing fields."""

        def as_tuple(v):
            return tuple(as_tuple(x) for x in v) if isinstance(v, list) else v

        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - fields)
        if unknown:
            raise GtnInputError(f"skill spec: unknown fields {unknown}; known fields are {sorted(fields)}")
        try:
            return cls(**{k: as_tuple(v) for k, v in data.items()})
        except TypeError as err:
            raise GtnInputError(f"skill spec {data.get('name')!r}: {err}") from None

    def branch_index(self, branch: str) -> int:
        try:
            return self.branches.index(branch)
        except ValueError:
            raise GtnInputError(
                f"skill {self.name!r} has no branch {branch!r}; its branches are {list(self.branches)}"
            ) from None
