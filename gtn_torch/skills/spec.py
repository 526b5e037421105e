"""What a skill is, independent of how it is modelled or executed."""

from __future__ import annotations

import dataclasses

from gtn_torch.errors import GtnInputError


@dataclasses.dataclass(frozen=True)
class SkillSpec:
    """A skill ``a`` with its objects ``O_a`` and branches ``B_a``.

    The task-parameter frames of the skill are, in this fixed order, the robot's end-effector pose at
    the start of the execution followed by the poses of ``objects`` in the initial state.

    Attributes:
        name: unique skill name, e.g. ``"pick_bin"``.
        objects: names of the objects the skill acts on (``O_a``); their initial poses are frames 1..P-1.
        branches: branch names (``B_a``), e.g. ``("centre", "wall_xp", ...)``; at least one.
        components_per_branch: length of each branch's left-to-right chain of HSMM components.
    """

    name: str
    objects: tuple[str, ...]
    branches: tuple[str, ...] = ("default",)
    components_per_branch: int = 6

    def __post_init__(self) -> None:
        if not self.branches:
            raise GtnInputError(f"skill {self.name!r}: needs at least one branch")
        if len(set(self.branches)) != len(self.branches):
            raise GtnInputError(f"skill {self.name!r}: duplicate branch names {self.branches}")
        if self.components_per_branch < 1:
            raise GtnInputError(f"skill {self.name!r}: components_per_branch must be >= 1")
        object.__setattr__(self, "objects", tuple(self.objects))
        object.__setattr__(self, "branches", tuple(self.branches))

    @property
    def n_frames(self) -> int:
        return 1 + len(self.objects)

    def branch_index(self, branch: str) -> int:
        try:
            return self.branches.index(branch)
        except ValueError:
            raise GtnInputError(
                f"skill {self.name!r} has no branch {branch!r}; its branches are {list(self.branches)}"
            ) from None
