"""Feature extractors for the branch and edge selectors (paper eqs. 4 and 8).

All features are float64 vectors of fixed size per skill / node.

Orientation encoding (documented once, used everywhere here):

* ``rotation="quat"``: a relative orientation is the unit quaternion ``q_ij = q_i^* ⊗ q_j`` (wxyz),
  i.e. the orientation of frame ``j`` expressed in frame ``i`` (body convention, as in
  ``docs/design.md``). Because ``q`` and ``-q`` are the same rotation the sign is fixed to
  ``w >= 0``; 4 numbers.
* ``rotation="logmap"``: the rotation vector ``Log(q_ij)`` (axis * angle, radians, angle in
  ``[0, pi]`` after the ``w >= 0`` canonicalisation); 3 numbers (the ablation of algorithm.md §3).

A relative translation ``b_ij = R(q_i)^T (p_j - p_i)`` is the position of frame ``j`` in frame ``i``
(3 numbers). Facts are appended as numbers by a :class:`FactEncoder` with a declared schema.

Symmetric objects (beyond the paper, switchable): an object whose pose is defined only up to a
rotation group (``SkillSpec.object_symmetries``, e.g. a cube box) has many equal orientations, and a
relative frame built from its recorded orientation mixes them: a box lying on another face rotates
``R_box^T (p_bin - p_box)`` by 90 deg and the wall it stands at is lost. With ``object_symmetries``
(object -> group; :meth:`RelativeFrameChain` and :meth:`EdgeFeature.for_skills` take
``canonical_symmetric=True`` to collect them from the skills) every such pose is replaced by its
canonical equivalent (:func:`gtn_torch.geometry.symmetry.canonical_symmetric_pose`, the same
canonicalisation as the skill models) before any relative transform is taken. Facts (e.g. which face
the barcode is on) still carry what the orientation told.

Beyond the paper, switchable (defaults reproduce the paper's features):

* ``chain_translation="in_next"``: a chain transform's translation is the position of frame ``i`` in
  frame ``j`` (``R_j^T (p_i - p_j)``, e.g. the box inside the bin) instead of ``j`` in ``i``. Both are
  the same relative transform; the second keeps the later frame (typically a fixture) as the reference,
  so a yaw of the moving object does not rotate the coordinates that say where it sits.
* ``fold=True``: every relative transform also contributes the absolute values of its translation and
  of its rotation's vector part (:func:`fold_transform`). A linear classifier then sees mirror-symmetric
  conditions ("near either wall", "tilted either way", "centre" = small ``|x|`` and ``|y|``) as
  half-spaces; logistic regression stays the learner.
* ``fold_order=[frames]`` (with ``fold``; the application's square fixtures): a fold whose translation is
  expressed in one of these frames also contributes the smaller and the larger of its ``|x|`` and ``|y|``
  (:func:`fold_order`). Conditions that a square fixture's quarter turns leave alone become half-spaces
  too: "in a corner" (both walls near: the smaller is large) and "in the centre" (the larger is small) are
  conjunctions of two folded half-spaces, which no single row of the fold separates. Other frames gain
  nothing: in a rectangle, |x| and |y| measure different things.
* ``fact_joint=True`` (every extractor): the facts also as one one-hot over their combinations
  (:class:`FactEncoder`), so a decision that depends on a conjunction of facts is one weight per
  combination, and an unseen combination is far from the data.
* ``EdgeFeature(current_positions=True)``: ``h`` also holds the position of every frame of the node in
  every other one in the current state (:func:`pairwise_positions`, optionally folded), so a node with
  many objects (``start``) sees e.g. where the box sits inside the bin, not only where it must go.
* ``EdgeFeature.for_skills(skill_views="start" | "all")``: ``h`` of the start node (or of every node)
  also holds the current state as the skills' branch features see it: the transforms of every skill's
  chain (``ee -> objects -> context_objects``), each pair once (``current_pairs``). Which skill comes
  first can depend on where the workpiece sits in its fixture (a box in a corner of the bin is shifted
  out before it is picked); the goal-relative ``h_tG`` does not say that, a skill's own frames do.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.geometry.quaternion import quat_apply, quat_canonical, quat_conjugate, quat_log, quat_multiply
from gtn_torch.geometry.symmetry import canonical_symmetric_pose
from gtn_torch.skills.spec import SYMMETRY_GROUPS, SkillSpec
from gtn_torch.state import State

ROTATIONS = ("quat", "logmap")


def _check_rotation(rotation: str) -> str:
    if rotation not in ROTATIONS:
        raise GtnInputError(f"rotation: expected one of {ROTATIONS}, got {rotation!r}")
    return rotation


def encode_rotation(q: torch.Tensor, rotation: str) -> torch.Tensor:
    """Encode unit quaternions ``q: (..., 4)`` wxyz as ``(..., 4)`` (``w >= 0``) or ``(..., 3)`` log-map."""
    q = quat_canonical(q / q.norm(dim=-1, keepdim=True))
    if rotation == "quat":
        return q
    return quat_log(q)


def relative_pose(pose_i: torch.Tensor, pose_j: torch.Tensor, rotation: str = "quat") -> torch.Tensor:
    """Relative transform from frame ``i`` to frame ``j``.

    Args:
        pose_i, pose_j: (..., 7) poses ``[x, y, z, qw, qx, qy, qz]`` in the world frame.
        rotation: ``"quat"`` or ``"logmap"`` (see module docstring).
    Returns:
        (..., 7) ``[R_i^T (p_j - p_i), q_i^* ⊗ q_j]`` (w >= 0) or (..., 6) with the log-map.
    """
    qi_inv = quat_conjugate(pose_i[..., 3:])
    b = quat_apply(qi_inv, pose_j[..., :3] - pose_i[..., :3])
    q = quat_multiply(qi_inv, pose_j[..., 3:])
    return torch.cat([b, encode_rotation(q, rotation)], dim=-1)


def rotation_dim(rotation: str) -> int:
    return 4 if _check_rotation(rotation) == "quat" else 3


CHAIN_TRANSLATIONS = ("in_prev", "in_next")


def _check_chain_translation(value: str) -> str:
    if value not in CHAIN_TRANSLATIONS:
        raise GtnInputError(f"chain_translation: expected one of {CHAIN_TRANSLATIONS}, got {value!r}")
    return value


def chain_transform(
    pose_i: torch.Tensor, pose_j: torch.Tensor, rotation: str = "quat", translation: str = "in_prev"
) -> torch.Tensor:
    """:func:`relative_pose` with the translation in frame ``i`` (``"in_prev"``, the paper) or the
    position of frame ``i`` in frame ``j`` (``"in_next"``: ``R_j^T (p_i - p_j)``).

    Args:
        pose_i, pose_j: (..., 7) world poses.
    Returns:
        (..., 3 + rot) translation then the rotation ``q_i^* ⊗ q_j`` (encoded as ``rotation``).
    """
    out = relative_pose(pose_i, pose_j, rotation)
    if _check_chain_translation(translation) == "in_prev":
        return out
    b = quat_apply(quat_conjugate(pose_j[..., 3:]), pose_i[..., :3] - pose_j[..., :3])
    return torch.cat([b, out[..., 3:]], dim=-1)


def fold_transform(t: torch.Tensor, rotation: str = "quat") -> torch.Tensor:
    """(..., 6) ``[|translation|, |rotation vector part|]`` of encoded transforms ``t: (..., 3 + rot)``.

    For ``"quat"`` the vector part is ``(qx, qy, qz)`` (after ``w >= 0``), for ``"logmap"`` the rotation
    vector itself; elementwise absolute values (the mirror images of a transform fold onto one point).
    """
    vec = t[..., 4:] if rotation_dim(rotation) == 4 else t[..., 3:]
    return torch.cat([t[..., :3].abs(), vec.abs()], dim=-1)


def fold_order(t: torch.Tensor) -> torch.Tensor:
    """(..., 2) the smaller and the larger of ``|x|`` and ``|y|`` of translations ``t: (..., >= 2)``
    (the first two numbers of a transform: the plane of the reference frame, e.g. a bin's floor)."""
    a = t[..., :2].abs()
    return torch.stack([a.amin(dim=-1), a.amax(dim=-1)], dim=-1)


def pairwise_positions(
    poses: torch.Tensor, fold: bool = False, order: Sequence[bool] | None = None
) -> torch.Tensor:
    """Position of every frame in every other frame: ``R_j^T (p_i - p_j)`` for ordered ``i != j``.

    Args:
        poses: (P, 7) world poses.
        fold: also append the absolute values.
        order: (P,) per frame ``j``: also append :func:`fold_order` of the positions in it (with ``fold``).
    Returns:
        (P (P - 1) * 3,), twice that with ``fold``, then 2 per position in an ``order`` frame; pairs in
        row-major ``(j, i)`` order.
    """
    P = poses.shape[0]
    if P < 2:
        return torch.zeros(0, dtype=poses.dtype)
    j, i = torch.meshgrid(torch.arange(P), torch.arange(P), indexing="ij")
    keep = (i != j).reshape(-1)
    i, j = i.reshape(-1)[keep], j.reshape(-1)[keep]
    b = quat_apply(quat_conjugate(poses[j, 3:]), poses[i, :3] - poses[j, :3])  # (P (P - 1), 3)
    if not fold:
        return b.reshape(-1)
    parts = [b.reshape(-1), b.abs().reshape(-1)]
    if order is not None and any(order):
        parts.append(fold_order(b[torch.tensor(list(order))[j]]).reshape(-1))
    return torch.cat(parts)


def _check_fold_order(fold: bool, frames: Sequence[str] | None) -> tuple[str, ...]:
    if frames is None:
        return ()
    if isinstance(frames, str | bool) or not all(isinstance(f, str) for f in frames):
        raise GtnInputError(f"fold_order: expected a list of frame names (square fixtures), got {frames!r}")
    if frames and not fold:
        raise GtnInputError("fold_order: needs fold=True (it orders the folded translation)")
    return tuple(frames)


def _known_frames(objects_by_node: Mapping[str, Sequence[str]]) -> set[str]:
    """``"ee"`` and every object of some node: the frames a feature can name."""
    return {"ee", *(o for objs in objects_by_node.values() for o in objs)}


def _check_frames_known(frames: Sequence[str], objects_by_node: Mapping[str, Sequence[str]]) -> None:
    known = _known_frames(objects_by_node)
    unknown = sorted(set(frames) - known)
    if unknown and objects_by_node:
        raise GtnInputError(f"fold_order: {unknown} are not frames of any node; known: {sorted(known)}")


MAX_JOINT = 256  # largest joint one-hot of the facts (FactEncoder(joint=True))


class FactEncoder:
    """Discrete facts as numbers, by a declared schema (dict order is the feature order).

    ``schema[name]`` is ``"bool"`` (one number, 1/0), ``"number"`` (the value itself) or a sequence of
    categories (one-hot over the declared vocabulary). A fact missing from the state encodes as 0
    (all zeros for a categorical one), i.e. "not known yet". An undeclared value raises.

    ``joint=True`` (beyond the paper) appends one more one-hot: the combination of all bool and
    categorical facts (a bool true or not; a category or "not known"), ``prod(2 or len(vocab) + 1)``
    numbers, at most :data:`MAX_JOINT`. A linear row over it can give every combination its own answer
    (a decision that hangs on a conjunction, "bound for the peg *and* lying", needs no product of weights),
    and a combination no sample showed is a coordinate the data never set: far from them in the selector's
    standardised units, so a Bayesian selector is unsure there instead of extrapolating.
    """

    def __init__(self, schema: Mapping[str, Any] | None = None, joint: bool = False) -> None:
        self.schema: dict[str, Any] = {}
        for name, kind in (schema or {}).items():
            if kind in ("bool", "number"):
                self.schema[str(name)] = kind
            elif isinstance(kind, Sequence) and not isinstance(kind, str) and len(kind) > 0:
                vocab = [str(v) for v in kind]
                if len(set(vocab)) != len(vocab):
                    raise GtnInputError(f"fact schema {name!r}: duplicate categories {vocab}")
                self.schema[str(name)] = vocab
            else:
                raise GtnInputError(
                    f"fact schema {name!r}: expected 'bool', 'number' or a non-empty list of categories, "
                    f"got {kind!r}"
                )
        self.joint = bool(joint)
        # the joint one-hot's factors: (name, number of values) of every bool and categorical fact
        self._factors = [(n, 2 if k == "bool" else len(k) + 1) for n, k in self.schema.items() if k != "number"]
        if self.joint and self.joint_dim > MAX_JOINT:
            raise GtnInputError(
                f"fact_joint: the facts {[n for n, _ in self._factors]} have {self.joint_dim} combinations, "
                f"more than {MAX_JOINT}; turn fact_joint off for this schema"
            )

    @property
    def joint_dim(self) -> int:
        """Size of the joint one-hot (0 without ``joint`` or without bool / categorical facts)."""
        if not (self.joint and self._factors):
            return 0
        return math.prod(k for _, k in self._factors)

    @property
    def dim(self) -> int:
        return sum(len(k) if isinstance(k, list) else 1 for k in self.schema.values()) + self.joint_dim

    def __call__(self, facts: Mapping[str, Any]) -> torch.Tensor:
        """(dim,) float64 encoding of ``facts``."""
        out: list[float] = []
        joint = 0  # the combination's place in the joint one-hot (bool and categorical facts, schema order)
        for name, kind in self.schema.items():
            value = facts.get(name)
            if isinstance(kind, list):
                one_hot = [0.0] * len(kind)
                code = 0
                if value is not None:
                    if str(value) not in kind:
                        raise GtnInputError(f"fact {name!r}: value {value!r} is not in its vocabulary {kind}")
                    code = kind.index(str(value)) + 1
                    one_hot[code - 1] = 1.0
                out.extend(one_hot)
                joint = joint * (len(kind) + 1) + code
            elif kind == "bool":
                out.append(1.0 if value is not None and bool(value) else 0.0)
                joint = joint * 2 + int(out[-1])
            elif value is None:
                out.append(0.0)
            else:
                try:
                    out.append(float(value))
                except (TypeError, ValueError):
                    raise GtnInputError(f"fact {name!r}: expected a number, got {value!r}") from None
        if self.joint_dim:
            one_hot = [0.0] * self.joint_dim
            one_hot[joint] = 1.0
            out.extend(one_hot)
        return torch.tensor(out, dtype=torch.float64)

    def config(self) -> dict:
        return dict(self.schema)

    def blocks(self, prefix: str = "fact") -> list[tuple[str, int]]:
        """``[(f"{prefix}/{name}", size)]`` in feature order (a categorical fact is one block), then
        ``f"{prefix}/joint"`` with ``joint``."""
        out = [(f"{prefix}/{n}", len(k) if isinstance(k, list) else 1) for n, k in self.schema.items()]
        return out + ([(f"{prefix}/joint", self.joint_dim)] if self.joint_dim else [])


def _transform_blocks(name: str, rotation: str) -> list[tuple[str, int]]:
    return [(f"{name}/translation", 3), (f"{name}/rotation", rotation_dim(rotation))]


def _objects_of(
    skill_or_node: SkillSpec | str, objects_by_node: Mapping[str, Sequence[str]], with_context: bool = False
) -> tuple[str, ...]:
    """A spec's ``objects`` (``branch_objects`` ``with_context``), or a node's entry in ``objects_by_node``."""
    if isinstance(skill_or_node, SkillSpec):
        return skill_or_node.branch_objects if with_context else skill_or_node.objects
    try:
        return tuple(objects_by_node[skill_or_node])
    except KeyError:
        raise GtnInputError(
            f"skill_or_node: unknown node {skill_or_node!r}; known nodes are {sorted(objects_by_node)}"
        ) from None


def all_objects(skills: Mapping[str, SkillSpec]) -> list[str]:
    """Every object a skill's frames name (``objects`` and ``context_objects``), sorted."""
    return sorted({o for spec in skills.values() for o in spec.branch_objects})


def _node_name(skill_or_node: SkillSpec | str) -> str:
    return skill_or_node.name if isinstance(skill_or_node, SkillSpec) else skill_or_node


def _check_current_pairs(
    pairs: Mapping[str, Sequence[Sequence[str]]] | None, objects_by_node: Mapping[str, Sequence[str]]
) -> dict[str, tuple[tuple[str, str], ...]]:
    """node -> ``(a, b)`` frame pairs (``"ee"`` or an object of some node), validated."""
    known = _known_frames(objects_by_node)
    out: dict[str, tuple[tuple[str, str], ...]] = {}
    for node, node_pairs in (pairs or {}).items():
        if node not in objects_by_node:
            raise GtnInputError(f"current_pairs: unknown node {node!r}; known nodes are {sorted(objects_by_node)}")
        checked = []
        for pair in node_pairs:
            pair = tuple(str(f) for f in pair)
            if len(pair) != 2 or pair[0] == pair[1] or not set(pair) <= known:
                raise GtnInputError(
                    f"current_pairs[{node!r}]: expected pairs of two different frames among {sorted(known)}, "
                    f"got {list(pair)}"
                )
            checked.append(pair)
        out[str(node)] = tuple(checked)
    return out


def _symmetries_of(skills: Mapping[str, SkillSpec]) -> dict[str, str]:
    """object -> symmetry group over all skills (``SkillSpec.object_symmetries``)."""
    out: dict[str, str] = {}
    for spec in skills.values():
        for obj, group in spec.object_symmetries:
            if out.get(obj, group) != group:
                raise GtnInputError(f"skills: object {obj!r} has two symmetry groups {out[obj]!r} and {group!r}")
            out[obj] = group
    return out


def _check_symmetries(object_symmetries: Mapping[str, str] | None) -> dict[str, str]:
    out = {str(k): str(v) for k, v in (object_symmetries or {}).items()}
    bad = {k: v for k, v in out.items() if v not in SYMMETRY_GROUPS}
    if bad:
        raise GtnInputError(f"object_symmetries: expected groups in {list(SYMMETRY_GROUPS)}, got {bad}")
    return out


def object_pose(state: State, name: str, object_symmetries: Mapping[str, str]) -> torch.Tensor:
    """(7,) pose of object ``name``; canonical (see module docstring) if it has a symmetry group."""
    pose = state.object_pose(name)
    group = object_symmetries.get(name)
    return pose if group is None else canonical_symmetric_pose(pose, group)


def _check_state(state: Any, name: str) -> State:
    if not isinstance(state, State):
        raise GtnInputError(f"{name}: expected a gtn_torch.state.State, got {type(state).__name__}")
    return state


class FeatureExtractor(abc.ABC):
    """A map ``(state, skill or node, goal) -> (d,)`` float64 feature vector.

    ``dim(skill_or_node)`` gives ``d``; ``config()`` and :func:`extractor_from_config` rebuild an equal
    extractor from JSON (used by checkpoints).
    """

    name: str = "base"

    @abc.abstractmethod
    def __call__(
        self, state: State, skill_or_node: SkillSpec | str, goal: State | None = None
    ) -> torch.Tensor:
        """(d,) float64 feature."""

    @abc.abstractmethod
    def dim(self, skill_or_node: SkillSpec | str) -> int:
        """Feature size for this skill / node."""

    @abc.abstractmethod
    def config(self) -> dict:
        """JSON-serialisable constructor arguments plus ``"type"``."""

    def blocks(self, skill_or_node: SkillSpec | str) -> list[tuple[str, int]]:
        """``[(name, size)]``: the feature's named blocks in order, sizes summing to :meth:`dim`
        (one relative frame's translation or rotation, one fact, ...); used by selectors for ARD priors
        and explanations. Default: one block per coordinate."""
        return [(f"x[{j}]", 1) for j in range(self.dim(skill_or_node))]


class RelativeFrameChain(FeatureExtractor):
    """Branch-selector feature ``v = (F_01, ..., F_(P-1)P, facts)`` (eq. 4).

    Frames: 0 = end-effector pose, then the poses of the skill's objects in ``SkillSpec.branch_objects``
    order (its ``objects``, then its ``context_objects``). Each ``F_(i)(i+1)`` is :func:`relative_pose`
    (3 + 4, or 3 + 3 with ``rotation="logmap"``). Facts of ``state`` follow (see :class:`FactEncoder`);
    optionally the gripper value.

    Args:
        skills: skill name -> SkillSpec (needed when called with a node name instead of a spec).
        facts: fact schema for :class:`FactEncoder`.
        rotation: ``"quat"`` | ``"logmap"``.
        include_gripper: append the gripper value (1 number) after the chain.
        objects_by_node: extra node -> objects entries (for calls with a node name).
        object_symmetries: object -> symmetry group; those poses are canonicalised first (module
            docstring). Default: none (the paper).
        canonical_symmetric: also collect ``object_symmetries`` from ``skills``.
        chain_translation: ``"in_prev"`` (the paper: frame ``j`` in frame ``i``) or ``"in_next"``
            (frame ``i`` in frame ``j``); see the module docstring.
        fold: append :func:`fold_transform` of every transform (6 numbers each) after the chain.
        fold_order: frames (square fixtures) whose transforms' translations also give
            :func:`fold_order` (2 numbers each, after the folds; needs ``fold``).
        fact_joint: append the joint one-hot of the facts (:class:`FactEncoder`, beyond the paper).
    """

    name = "relative_frame_chain"

    def __init__(
        self,
        skills: Mapping[str, SkillSpec] | None = None,
        facts: Mapping[str, Any] | None = None,
        rotation: str = "quat",
        include_gripper: bool = False,
        objects_by_node: Mapping[str, Sequence[str]] | None = None,
        object_symmetries: Mapping[str, str] | None = None,
        canonical_symmetric: bool = False,
        chain_translation: str = "in_prev",
        fold: bool = False,
        fold_order: Sequence[str] | None = None,
        fact_joint: bool = False,
    ) -> None:
        self.object_symmetries = _check_symmetries(object_symmetries)
        if canonical_symmetric:
            self.object_symmetries = {**_symmetries_of(skills or {}), **self.object_symmetries}
        self.rotation = _check_rotation(rotation)
        self.chain_translation = _check_chain_translation(chain_translation)
        self.fold = bool(fold)
        self.fold_order = _check_fold_order(self.fold, fold_order)
        self.facts = FactEncoder(facts, joint=fact_joint)
        self.include_gripper = bool(include_gripper)
        self.objects_by_node: dict[str, tuple[str, ...]] = {
            name: spec.branch_objects for name, spec in (skills or {}).items()
        }
        self.objects_by_node.update({k: tuple(v) for k, v in (objects_by_node or {}).items()})
        _check_frames_known(self.fold_order, self.objects_by_node)

    def chain(self, state: State, objects: Sequence[str]) -> torch.Tensor:
        """(len(objects) * (3 + rot),) chain of relative transforms between consecutive frames,
        followed by their folds (``len(objects) * 6``) when ``fold`` and their orders
        (2 each) for translations in a ``fold_order`` frame."""
        frames = [state.ee_pose] + [object_pose(state, o, self.object_symmetries) for o in objects]
        if len(frames) < 2:
            return torch.zeros(0, dtype=torch.float64)
        poses = torch.stack(frames)  # (P+1, 7)
        t = chain_transform(poses[:-1], poses[1:], self.rotation, self.chain_translation)  # (P, 3 + rot)
        names = ["ee", *objects]
        return torch.cat([t.reshape(-1), *self.folds(t, self.translation_frames(zip(names[:-1], names[1:])))])

    def translation_frames(self, pairs: Iterable[Sequence[str]]) -> list[str]:
        """The frame each transform ``(a, b)`` of ``pairs`` expresses its translation in: ``b`` for
        ``chain_translation="in_next"``, else ``a``."""
        return [b if self.chain_translation == "in_next" else a for a, b in pairs]

    def folds(self, t: torch.Tensor, frames: Sequence[str | None]) -> list[torch.Tensor]:
        """The flat fold and order parts of transforms ``t: (P, 3 + rot)`` whose translations are expressed
        in ``frames`` (P,) (None: the world): none without ``fold``."""
        parts = [fold_transform(t, self.rotation).reshape(-1)] if self.fold else []
        square = [f in self.fold_order for f in frames]
        if any(square):
            parts.append(fold_order(t[torch.tensor(square)]).reshape(-1))
        return parts

    def fold_blocks(self, names: Sequence[str], frames: Sequence[str | None]) -> list[tuple[str, int]]:
        """Blocks of :meth:`folds` for transforms named ``names``: ``{name}/fold`` (6) each, ``{name}/order``
        (2) for those expressed in a ``fold_order`` frame."""
        out = [(f"{p}/fold", 6) for p in names] if self.fold else []
        return out + [(f"{p}/order", 2) for p, f in zip(names, frames, strict=True) if f in self.fold_order]

    def chain_blocks(self, objects: Sequence[str], prefix: str = "") -> list[tuple[str, int]]:
        """Blocks of :meth:`chain`: ``"{prefix}{a}->{b}/translation"``, ``.../rotation`` per transform, then
        ``.../fold`` (6) per transform with ``fold``, ``.../order`` (2) per transform in a ``fold_order``
        frame; frame ``ee`` is the end-effector."""
        frames = ["ee", *objects]
        pairs = [f"{prefix}{a}->{b}" for a, b in zip(frames[:-1], frames[1:])]
        out = [blk for p in pairs for blk in _transform_blocks(p, self.rotation)]
        return out + self.fold_blocks(pairs, self.translation_frames(zip(frames[:-1], frames[1:])))

    def chain_dim(self, objects: Sequence[str]) -> int:
        return sum(size for _, size in self.chain_blocks(objects))

    def __call__(
        self, state: State, skill_or_node: SkillSpec | str, goal: State | None = None
    ) -> torch.Tensor:
        state = _check_state(state, "state")
        parts = [self.chain(state, _objects_of(skill_or_node, self.objects_by_node, with_context=True))]
        if self.include_gripper:
            parts.append(torch.tensor([state.gripper], dtype=torch.float64))
        parts.append(self.facts(state.facts))
        return torch.cat(parts)

    def dim(self, skill_or_node: SkillSpec | str) -> int:
        objects = _objects_of(skill_or_node, self.objects_by_node, with_context=True)
        return self.chain_dim(objects) + int(self.include_gripper) + self.facts.dim

    def blocks(
        self, skill_or_node: SkillSpec | str, prefix: str = "", fact_prefix: str = "fact"
    ) -> list[tuple[str, int]]:
        out = self.chain_blocks(_objects_of(skill_or_node, self.objects_by_node, with_context=True), prefix)
        if self.include_gripper:
            out.append((f"{prefix}gripper", 1))
        return out + self.facts.blocks(fact_prefix)

    def config(self) -> dict:
        return {
            "type": type(self).__name__,
            "facts": self.facts.config(),
            "rotation": self.rotation,
            "include_gripper": self.include_gripper,
            "objects_by_node": {k: list(v) for k, v in self.objects_by_node.items()},
            "object_symmetries": dict(self.object_symmetries),
            "chain_translation": self.chain_translation,
            "fold": self.fold,
            "fold_order": list(self.fold_order),
            "fact_joint": self.facts.joint,
        }


class EdgeFeature(FeatureExtractor):
    """Edge-selector feature ``h = (h_tG, v_G)`` (eq. 8) for the outgoing edges of a node.

    ``h_tG`` holds, for the robot and then each object of the node (``objects_by_node``), the relative
    translation and rotation **from the current pose to the goal pose**: translation
    ``p_G - p_t`` in the world frame (``translation="world"``, default) or ``R_t^T (p_G - p_t)``
    (``"body"``), rotation ``q_t^* ⊗ q_G`` encoded as in the module docstring. Then the current
    gripper value and the current facts. ``v_G`` is the :class:`RelativeFrameChain` of the goal state
    over the same frames, followed by the goal's facts.

    Virtual nodes (``"start"``) need their objects in ``objects_by_node`` (typically all objects).
    Objects in ``object_symmetries`` are canonicalised first, in the state and in the goal (module
    docstring).

    Options beyond the paper (module docstring): ``chain_translation`` and ``fold`` apply to ``v_G``
    (and ``fold`` to ``h_tG``'s transforms too, ``fold_order`` with ``translation="body"``, where each
    object's goal offset is in its own frame); ``current_positions`` appends :func:`pairwise_positions` of
    the current robot and node objects (folded with ``fold``).
    """

    name = "edge_feature"

    def __init__(
        self,
        objects_by_node: Mapping[str, Sequence[str]],
        facts: Mapping[str, Any] | None = None,
        rotation: str = "quat",
        translation: str = "world",
        object_symmetries: Mapping[str, str] | None = None,
        chain_translation: str = "in_prev",
        fold: bool = False,
        fold_order: Sequence[str] | None = None,
        current_positions: bool = False,
        current_pairs: Mapping[str, Sequence[Sequence[str]]] | None = None,
        fact_joint: bool = False,
    ) -> None:
        self.object_symmetries = _check_symmetries(object_symmetries)
        if translation not in ("world", "body"):
            raise GtnInputError(f"translation: expected 'world' or 'body', got {translation!r}")
        self.translation = translation
        self.rotation = _check_rotation(rotation)
        self.objects_by_node = {str(k): tuple(v) for k, v in objects_by_node.items()}
        self.facts = FactEncoder(facts, joint=fact_joint)
        self.fold = bool(fold)
        self.current_positions = bool(current_positions)
        # the goal's chain over a node's objects (its chain / chain_dim / chain_blocks; the facts are ours)
        self._chain = RelativeFrameChain(
            rotation=rotation,
            object_symmetries=self.object_symmetries,
            chain_translation=chain_translation,
            fold=fold,
            fold_order=fold_order,
        )
        self.chain_translation = self._chain.chain_translation
        self.fold_order = self._chain.fold_order
        self.current_pairs = _check_current_pairs(current_pairs, self.objects_by_node)
        _check_frames_known(self.fold_order, self.objects_by_node)

    @classmethod
    def for_skills(
        cls,
        skills: Mapping[str, SkillSpec],
        start_objects: Sequence[str] | None = None,
        canonical_symmetric: bool = False,
        skill_views: str = "none",
        **kwargs: Any,
    ) -> EdgeFeature:
        """Objects per node from the skills; ``start`` gets ``start_objects`` (default: :func:`all_objects`);
        ``canonical_symmetric`` adds the skills' ``object_symmetries`` to ``object_symmetries``;
        ``skill_views`` (``"none"`` | ``"start"`` | ``"all"``) gives those nodes ``current_pairs``: every
        frame pair of the skills' branch chains, in skill order, each once (module docstring)."""
        if canonical_symmetric:
            kwargs["object_symmetries"] = {**_symmetries_of(skills), **dict(kwargs.get("object_symmetries") or {})}
        objects_by_node = {name: spec.objects for name, spec in skills.items()}
        objects_by_node["start"] = tuple(all_objects(skills) if start_objects is None else start_objects)
        if skill_views not in ("none", "start", "all"):
            raise GtnInputError(f"skill_views: expected 'none', 'start' or 'all', got {skill_views!r}")
        if skill_views != "none":
            pairs: list[tuple[str, str]] = []
            for spec in skills.values():
                frames = ("ee", *spec.branch_objects)
                pairs += [p for p in zip(frames[:-1], frames[1:]) if p not in pairs]
            nodes = ["start"] if skill_views == "start" else list(objects_by_node)
            kwargs["current_pairs"] = {node: pairs for node in nodes}
        return cls(objects_by_node, **kwargs)

    def _frame(self, state: State, name: str) -> torch.Tensor:
        return state.ee_pose if name == "ee" else object_pose(state, name, self.object_symmetries)

    def _to_goal(self, pose_t: torch.Tensor, pose_g: torch.Tensor) -> torch.Tensor:
        if self.translation == "body":
            return relative_pose(pose_t, pose_g, self.rotation)
        q = quat_multiply(quat_conjugate(pose_t[..., 3:]), pose_g[..., 3:])
        return torch.cat([pose_g[..., :3] - pose_t[..., :3], encode_rotation(q, self.rotation)], dim=-1)

    def __call__(
        self, state: State, skill_or_node: SkillSpec | str, goal: State | None = None
    ) -> torch.Tensor:
        state = _check_state(state, "state")
        if goal is None:
            raise GtnInputError("goal: EdgeFeature needs the goal state, got None")
        goal = _check_state(goal, "goal")
        objects = _objects_of(skill_or_node, self.objects_by_node)
        cur = torch.stack([self._frame(state, o) for o in ("ee", *objects)])  # (1+n, 7)
        tgt = torch.stack([self._frame(goal, o) for o in ("ee", *objects)])
        to_goal = self._to_goal(cur, tgt)  # (1+n, 3 + rot)
        parts = [to_goal.reshape(-1), *self._chain.folds(to_goal, self._to_goal_frames(objects))]
        parts += [torch.tensor([state.gripper], dtype=torch.float64), self.facts(state.facts)]
        parts += [self._chain.chain(goal, objects), self.facts(goal.facts)]
        if self.current_positions:
            parts.append(pairwise_positions(cur, self.fold, [f in self.fold_order for f in ("ee", *objects)]))
        pairs = self.current_pairs.get(_node_name(skill_or_node), ())
        if pairs:
            frames = {f: self._frame(state, f) for pair in pairs for f in pair}  # each frame once
            a = torch.stack([frames[i] for i, _ in pairs])
            b = torch.stack([frames[j] for _, j in pairs])
            t = chain_transform(a, b, self.rotation, self.chain_translation)  # (len(pairs), 3 + rot)
            parts += [t.reshape(-1), *self._chain.folds(t, self._chain.translation_frames(pairs))]
        return torch.cat(parts)

    def _to_goal_frames(self, objects: Sequence[str]) -> list[str | None]:
        """The frame each ``to_goal`` translation is expressed in: the world, or the frame itself (body)."""
        frames = ["ee", *objects]
        return list(frames) if self.translation == "body" else [None] * len(frames)

    def dim(self, skill_or_node: SkillSpec | str) -> int:
        return sum(size for _, size in self.blocks(skill_or_node))

    def blocks(self, skill_or_node: SkillSpec | str) -> list[tuple[str, int]]:
        """``to_goal/{frame}/...`` (and ``.../fold``, ``.../order``), ``gripper``, ``fact/...``, the goal's
        chain ``goal/{a}->{b}/...`` and ``goal_fact/...``, then ``pos/{i}_in_{j}`` (and ``pos_abs/...``,
        ``pos_order/...``), then the current pairs ``now/{a}->{b}/...``."""
        frames = ["ee", *_objects_of(skill_or_node, self.objects_by_node)]
        out = [blk for f in frames for blk in _transform_blocks(f"to_goal/{f}", self.rotation)]
        out += self._chain.fold_blocks([f"to_goal/{f}" for f in frames], self._to_goal_frames(frames[1:]))
        out += [("gripper", 1), *self.facts.blocks("fact")]
        out += self._chain.chain_blocks(frames[1:], prefix="goal/") + self.facts.blocks("goal_fact")
        if self.current_positions and len(frames) > 1:
            ij = [(i, j) for j in range(len(frames)) for i in range(len(frames)) if i != j]
            pairs = [f"{frames[i]}_in_{frames[j]}" for i, j in ij]
            out += [(f"pos/{p}", 3) for p in pairs]
            if self.fold:
                out += [(f"pos_abs/{p}", 3) for p in pairs]
                square = [frames[j] in self.fold_order for _, j in ij]
                out += [(f"pos_order/{p}", 2) for p, sq in zip(pairs, square, strict=True) if sq]
        pairs = self.current_pairs.get(_node_name(skill_or_node), ())
        current = [f"now/{a}->{b}" for a, b in pairs]
        out += [blk for p in current for blk in _transform_blocks(p, self.rotation)]
        return out + self._chain.fold_blocks(current, self._chain.translation_frames(pairs))

    def config(self) -> dict:
        return {
            "type": type(self).__name__,
            "objects_by_node": {k: list(v) for k, v in self.objects_by_node.items()},
            "facts": self.facts.config(),
            "rotation": self.rotation,
            "translation": self.translation,
            "object_symmetries": dict(self.object_symmetries),
            "chain_translation": self.chain_translation,
            "fold": self.fold,
            "fold_order": list(self.fold_order),
            "current_positions": self.current_positions,
            "current_pairs": {k: [list(p) for p in v] for k, v in self.current_pairs.items()},
            "fact_joint": self.facts.joint,
        }


class FullState(FeatureExtractor):
    """World-frame state (the FUL ablation): ``[ee_pose (7), gripper, pose of each object (7), facts]``.

    Objects are the declared ``objects`` (all objects of the application, fixed order), whatever the
    skill; quaternions with ``w >= 0`` (or log-map). With ``with_goal=True`` (edge selectors) the same
    vector of the goal state is appended.
    """

    name = "full_state"

    def __init__(
        self,
        objects: Sequence[str],
        facts: Mapping[str, Any] | None = None,
        rotation: str = "quat",
        with_goal: bool = False,
        fact_joint: bool = False,
    ) -> None:
        self.objects = tuple(objects)
        self.rotation = _check_rotation(rotation)
        self.facts = FactEncoder(facts, joint=fact_joint)
        self.with_goal = bool(with_goal)

    def _one(self, state: State) -> torch.Tensor:
        poses = torch.stack([state.ee_pose] + [state.object_pose(o) for o in self.objects])
        enc = torch.cat([poses[:, :3], encode_rotation(poses[:, 3:], self.rotation)], dim=-1)
        g = torch.tensor([state.gripper], dtype=torch.float64)
        return torch.cat([enc[:1].reshape(-1), g, enc[1:].reshape(-1), self.facts(state.facts)])

    def __call__(self, state: State, skill_or_node: SkillSpec | str | None = None, goal: State | None = None):
        parts = [self._one(_check_state(state, "state"))]
        if self.with_goal:
            if goal is None:
                raise GtnInputError("goal: FullState(with_goal=True) needs the goal state, got None")
            parts.append(self._one(_check_state(goal, "goal")))
        return torch.cat(parts)

    def dim(self, skill_or_node: SkillSpec | str | None = None) -> int:
        one = (1 + len(self.objects)) * (3 + rotation_dim(self.rotation)) + 1 + self.facts.dim
        return one * (2 if self.with_goal else 1)

    def blocks(self, skill_or_node: SkillSpec | str | None = None) -> list[tuple[str, int]]:
        """``ee/...``, ``gripper``, ``{object}/...``, ``fact/...`` (then the same with ``goal/``)."""
        def one(p: str) -> list[tuple[str, int]]:
            out = [*_transform_blocks(f"{p}ee", self.rotation), (f"{p}gripper", 1)]
            out += [blk for o in self.objects for blk in _transform_blocks(f"{p}{o}", self.rotation)]
            return out + self.facts.blocks(f"{p}fact")

        return one("") + (one("goal/") if self.with_goal else [])

    def config(self) -> dict:
        return {
            "type": type(self).__name__,
            "objects": list(self.objects),
            "facts": self.facts.config(),
            "rotation": self.rotation,
            "with_goal": self.with_goal,
            "fact_joint": self.facts.joint,
        }


EXTRACTORS: dict[str, type[FeatureExtractor]] = {
    "RelativeFrameChain": RelativeFrameChain,
    "EdgeFeature": EdgeFeature,
    "FullState": FullState,
}


def extractor_from_config(config: Mapping[str, Any]) -> FeatureExtractor:
    """Rebuild an extractor from its :meth:`FeatureExtractor.config`."""
    config = dict(config)
    kind = config.pop("type", None)
    if kind not in EXTRACTORS:
        raise GtnInputError(f"feature config 'type': expected one of {sorted(EXTRACTORS)}, got {kind!r}")
    return EXTRACTORS[kind](**config)
