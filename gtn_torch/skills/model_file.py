"""The skill-model file format: one safetensors file, the model's state_dict plus JSON metadata (no pickle).

Format version 2. The JSON metadata lives in the safetensors header under the key ``"gtn_torch"``::

    {"format_version": 2, "kind": "tp_hsmm", "spec": {...SkillSpec...}, "manifold": [...], "dt_s": float,
     "skill": str, "branches": [...], "objects": [...], "frames": [...], "sha256": hex}

``skill`` / ``branches`` / ``objects`` / ``frames`` restate the spec so a reader sees what the tensors belong
to (frame names: ``"start"``, the objects, ``"goal:<object>"``); ``sha256`` hashes every tensor (name, dtype,
shape, bytes, in name order). Tensors are the state_dict of :class:`~gtn_torch.skills.tp_hsmm.TPHSMM`
(``mu``, ``raw_chol``, ``raw_dur_mean``, ``raw_dur_std``, ``n_demos``, ``reg``), float64 on CPU.

Reading refuses (``ModelFormatError`` naming the file and the field) an unreadable file, another format version,
metadata that contradicts itself or the expected spec (e.g. reordered branches or frames), a hash mismatch, and
values out of physical range: non-finite tensors, non-unit quaternions in the means, covariances that are not
positive definite, non-positive durations or ``dt_s``, negative regularisation, branches without demos.

This module knows no model class (``tp_hsmm`` imports it, not the other way round).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.geometry.manifold import Manifold, Quaternion
from gtn_torch.skills.spec import SkillSpec

__all__ = ["FORMAT_VERSION", "ModelFileContent", "frame_names", "read_model_file", "tensor_digest", "write_model_file"]

FORMAT_VERSION = 2
KEY = "gtn_torch"
TENSORS = ("mu", "raw_chol", "raw_dur_mean", "raw_dur_std", "n_demos", "reg")
# |norm - 1| accepted for the stored quaternion means (they are written normalised to float64 precision)
UNIT_TOL = 1e-6


@dataclasses.dataclass
class ModelFileContent:
    """What :func:`read_model_file` checked: spec, manifold, dt_s, the tensors and the raw metadata."""

    path: Path
    spec: SkillSpec
    manifold: Manifold
    dt_s: float
    tensors: dict[str, torch.Tensor]
    meta: dict


def frame_names(spec: SkillSpec) -> list[str]:
    """The skill's frames in order: ``"start"`` (the hand at the start), its objects, ``"goal:<object>"``."""
    return ["start", *spec.objects, *(f"goal:{o}" for o in spec.goal_objects)]


def tensor_digest(tensors: dict[str, torch.Tensor]) -> str:
    """sha256 over every tensor's name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def _describe_spec(spec: SkillSpec) -> dict:
    return {
        "skill": spec.name,
        "branches": list(spec.branches),
        "objects": list(spec.objects),
        "frames": frame_names(spec),
    }


def write_model_file(
    path: str | os.PathLike, state: dict[str, torch.Tensor], spec: SkillSpec, manifold: Manifold, dt_s: float, kind: str
) -> None:
    """Write ``state`` (a model's state_dict) with its metadata to ``path`` atomically (temp file + rename)."""
    tensors = {}
    for name, t in state.items():
        t = t.detach().cpu().contiguous()
        tensors[name] = t if not t.is_floating_point() else t.to(torch.float64)
    meta = {
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "spec": spec.to_json(),
        "manifold": manifold.describe(),
        "dt_s": float(dt_s),
        **_describe_spec(spec),
        "sha256": tensor_digest(tensors),
    }
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata={KEY: json.dumps(meta)})
    os.replace(tmp, path)


def _field(meta: dict, name: str, typ, path) -> object:
    if name not in meta:
        raise ModelFormatError(f"{path}: metadata field {name!r} is missing")
    value = meta[name]
    if not isinstance(value, typ) or isinstance(value, bool):
        raise ModelFormatError(f"{path}: metadata field {name!r} has type {type(value).__name__}, expected {typ}")
    return value


def _spec_difference(a: SkillSpec, b: SkillSpec) -> str | None:
    for f in dataclasses.fields(SkillSpec):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if va != vb:
            show = [list(v) if isinstance(v, tuple) else v for v in (va, vb)]
            return f"{f.name}: file {show[0]!r}, expected {show[1]!r}"
    return None


def read_model_file(
    path: str | os.PathLike, expect_spec: SkillSpec | None = None, kind: str = "tp_hsmm"
) -> ModelFileContent:
    """Read and check a model file (see the module docstring for what is refused).

    Args:
        path: the ``.safetensors`` file.
        expect_spec: the spec the caller expects (e.g. from ``library.json``); any difference is refused.
        kind: the model kind expected in the metadata.

    Raises:
        ModelFormatError: naming the file and the field.
    """
    path = Path(path)
    try:
        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as err:  # safetensors raises its own error types for truncated / foreign files
        raise ModelFormatError(f"{path}: not a readable safetensors model file ({err})") from err
    if KEY not in header:
        raise ModelFormatError(f"{path}: metadata field {KEY!r} is missing (not a gtn_torch model)")
    try:
        meta = json.loads(header[KEY])
    except json.JSONDecodeError as err:
        raise ModelFormatError(f"{path}: metadata field {KEY!r} is not valid JSON ({err})") from err
    if not isinstance(meta, dict):
        raise ModelFormatError(f"{path}: metadata field {KEY!r} must be a JSON object")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        hint = (
            " (version 1 files carry neither their spec nor a content hash and cannot be checked: learn the skill "
            "again, e.g. SkillLibrary.fit, and save it)"
            if version == 1
            else ""
        )
        raise ModelFormatError(
            f"{path}: field 'format_version' is {version!r}; this code reads format_version {FORMAT_VERSION}{hint}"
        )
    if meta.get("kind") != kind:
        raise ModelFormatError(f"{path}: field 'kind' is {meta.get('kind')!r}, expected {kind!r}")
    s = _field(meta, "spec", dict, path)
    try:
        for name, typ in (("name", str), ("objects", list), ("branches", list), ("components_per_branch", int)):
            _field(s, name, typ, path)
        spec = SkillSpec.from_json(s)
    except GtnInputError as err:
        if isinstance(err, ModelFormatError):
            raise
        raise ModelFormatError(f"{path}: field 'spec' is invalid: {err}") from err
    for name, value in _describe_spec(spec).items():
        if meta.get(name) != value:
            raise ModelFormatError(f"{path}: field {name!r} is {meta.get(name)!r} but the file's spec says {value!r}")
    if expect_spec is not None:
        diff = _spec_difference(spec, expect_spec)
        if diff is not None:
            raise ModelFormatError(
                f"{path}: field 'spec' differs from the expected spec of skill {expect_spec.name!r} ({diff})"
            )
    try:
        manifold = Manifold.from_description(_field(meta, "manifold", list, path))
    except GtnInputError as err:
        if isinstance(err, ModelFormatError):
            raise
        raise ModelFormatError(f"{path}: field 'manifold' is invalid: {err}") from err
    dt_s = float(_field(meta, "dt_s", float | int, path))
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ModelFormatError(f"{path}: field 'dt_s' is {dt_s!r}, expected seconds per step > 0")
    for name in TENSORS:
        if name not in tensors:
            raise ModelFormatError(f"{path}: tensor {name!r} is missing")
    extra = sorted(set(tensors) - set(TENSORS))
    if extra:
        raise ModelFormatError(f"{path}: unexpected tensors {extra}; a {kind} file holds {list(TENSORS)}")
    digest = _field(meta, "sha256", str, path)
    if tensor_digest(tensors) != digest:
        raise ModelFormatError(f"{path}: field 'sha256' does not match the tensors (the file was changed or corrupted)")
    _check_tensors(path, tensors, spec, manifold)
    return ModelFileContent(path, spec, manifold, dt_s, tensors, meta)


def _check_tensors(path: Path, t: dict[str, torch.Tensor], spec: SkillSpec, manifold: Manifold) -> None:
    B, K, P, E, d = (
        len(spec.branches),
        spec.components_per_branch,
        spec.n_frames,
        manifold.embed_dim,
        manifold.tangent_dim,
    )
    shapes = {
        "mu": (B, K, P, E),
        "raw_chol": (B, K, P, d, d),
        "raw_dur_mean": (B, K),
        "raw_dur_std": (B, K),
        "n_demos": (B,),
        "reg": (d,),
    }
    for name, shape in shapes.items():
        if tuple(t[name].shape) != shape:
            raise ModelFormatError(
                f"{path}: tensor {name!r} has shape {tuple(t[name].shape)}; the metadata (spec {spec.name!r}, "
                f"{B} branches, K={K}, {P} frames, manifold E={E} dt={d}) needs {shape}"
            )
        if name != "n_demos" and not (t[name].dtype == torch.float64 and torch.isfinite(t[name]).all()):
            raise ModelFormatError(f"{path}: tensor {name!r} must be finite float64, got {t[name].dtype}")
    for blk, s in zip(manifold.blocks, manifold.embed_slices):
        if isinstance(blk, Quaternion):
            err = (t["mu"][..., s].norm(dim=-1) - 1.0).abs().max().item()
            if err > UNIT_TOL:
                raise ModelFormatError(f"{path}: tensor 'mu' has non-unit quaternions (|norm - 1| up to {err:.3g})")
    diag = t["raw_chol"].diagonal(dim1=-2, dim2=-1)
    L = torch.tril(t["raw_chol"], -1) + torch.diag_embed(diag.exp())
    _, info = torch.linalg.cholesky_ex(L @ L.transpose(-1, -2))
    if bool((info != 0).any()) or bool((diag < -300).any()):
        raise ModelFormatError(f"{path}: tensor 'raw_chol' gives covariances that are not positive definite")
    for name, what in (("raw_dur_mean", "duration mean"), ("raw_dur_std", "duration std")):
        v = t[name].exp()
        if not bool(((v > 0) & torch.isfinite(v)).all()):
            raise ModelFormatError(f"{path}: tensor {name!r}: every {what} must be a positive finite number of steps")
    if t["n_demos"].dtype != torch.int64 or bool((t["n_demos"] < 1).any()):
        raise ModelFormatError(f"{path}: tensor 'n_demos' must be int64 >= 1 (demos per branch)")
    if bool((t["reg"] < 0).any()):
        raise ModelFormatError(f"{path}: tensor 'reg' must be >= 0 (variances)")


def load_checked_state(model: torch.nn.Module, content: ModelFileContent) -> None:
    """``model.load_state_dict`` of checked content (strict), errors as ModelFormatError naming the file."""
    try:
        model.load_state_dict(content.tensors, strict=True)
    except RuntimeError as err:
        raise ModelFormatError(f"{content.path}: tensors do not match the model: {err}") from err
