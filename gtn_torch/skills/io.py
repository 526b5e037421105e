"""Save / load TP-HSMM skill models: one safetensors file, tensors plus JSON metadata (no pickle).

The JSON metadata lives in the safetensors header under the key ``"gtn_torch"``:
``{"format_version": 1, "kind": "tp_hsmm", "spec": {...}, "manifold": [...], "dt_s": float}``.
Tensors: ``mu, Sigma, dur_mean, dur_std, n_demos, reg`` (see ``TPHSMM``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.geometry.manifold import Manifold
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.skills.tp_hsmm import TPHSMM

__all__ = ["FORMAT_VERSION", "save_model", "load_model"]

FORMAT_VERSION = 1
_KEY = "gtn_torch"
_TENSORS = ("mu", "Sigma", "dur_mean", "dur_std", "n_demos", "reg")


def save_model(model: TPHSMM, path: str | os.PathLike) -> None:
    """Write ``model`` to ``path`` (conventionally ``*.safetensors``); tensors are stored as
    float64 on CPU.
    """
    spec = model.spec
    meta = {
        "format_version": FORMAT_VERSION,
        "kind": "tp_hsmm",
        "spec": spec.to_json(),
        "manifold": model.manifold.describe(),
        "dt_s": model.dt_s,
        "reg": model.reg.tolist(),  # informative copy; the tensor 'reg' is authoritative
    }
    tensors = {}
    for name in _TENSORS:
        t = getattr(model, name).detach().cpu().contiguous()
        tensors[name] = t if name == "n_demos" else t.to(torch.float64)
    save_file(tensors, str(path), metadata={_KEY: json.dumps(meta)})


def _field(meta: dict, name: str, typ, path) -> object:
    if name not in meta:
        raise ModelFormatError(f"{path}: metadata field {name!r} is missing")
    value = meta[name]
    if not isinstance(value, typ):
        raise ModelFormatError(
            f"{path}: metadata field {name!r} has type {type(value).__name__}, expected {typ}"
        )
    return value


def load_model(path: str | os.PathLike) -> TPHSMM:
    """Read a model written by :func:`save_model`.

    Raises:
        ModelFormatError: unreadable file, missing/malformed metadata or tensors, or another format_version
            (the message names the file and the field).
    """
    path = Path(path)
    try:
        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as err:  # safetensors raises its own error types for truncated / foreign files
        raise ModelFormatError(f"{path}: not a readable safetensors model file ({err})") from err
    if _KEY not in header:
        raise ModelFormatError(f"{path}: metadata field {_KEY!r} is missing (not a gtn_torch model)")
    try:
        meta = json.loads(header[_KEY])
    except json.JSONDecodeError as err:
        raise ModelFormatError(f"{path}: metadata field {_KEY!r} is not valid JSON ({err})") from err
    if not isinstance(meta, dict):
        raise ModelFormatError(f"{path}: metadata field {_KEY!r} must be a JSON object")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise ModelFormatError(
            f"{path}: field 'format_version' is {version!r}; this code reads format_version {FORMAT_VERSION}"
        )
    if meta.get("kind") != "tp_hsmm":
        raise ModelFormatError(f"{path}: field 'kind' is {meta.get('kind')!r}, expected 'tp_hsmm'")
    s = _field(meta, "spec", dict, path)
    try:
        for name, typ in (("name", str), ("objects", list), ("branches", list), ("components_per_branch", int)):
            _field(s, name, typ, path)
        spec = SkillSpec.from_json(s)
    except GtnInputError as err:
        if isinstance(err, ModelFormatError):
            raise
        raise ModelFormatError(f"{path}: field 'spec' is invalid: {err}") from err
    try:
        manifold = Manifold.from_description(_field(meta, "manifold", list, path))
    except GtnInputError as err:
        if isinstance(err, ModelFormatError):
            raise
        raise ModelFormatError(f"{path}: field 'manifold' is invalid: {err}") from err
    dt_s = _field(meta, "dt_s", float | int, path)
    for name in _TENSORS:
        if name not in tensors:
            raise ModelFormatError(f"{path}: tensor {name!r} is missing")
    try:
        return TPHSMM(spec, manifold, *(tensors[n] for n in _TENSORS), dt_s=float(dt_s))
    except GtnInputError as err:
        if isinstance(err, ModelFormatError):
            raise
        raise ModelFormatError(f"{path}: tensors do not match the metadata: {err}") from err
