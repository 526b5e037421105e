"""Save / load TP-HSMM skill models (one safetensors file per model, see :mod:`gtn_torch.skills.model_file`).

Kept for users' scripts: ``save_model(model, path)`` is ``model.save(path)`` and ``load_model(path)`` is
``TPHSMM.load(path)``.
"""

from __future__ import annotations

import os

from gtn_torch.skills.model_file import FORMAT_VERSION
from gtn_torch.skills.spec import SkillSpec
from gtn_torch.skills.tp_hsmm import TPHSMM

__all__ = ["FORMAT_VERSION", "save_model", "load_model"]


def save_model(model: TPHSMM, path: str | os.PathLike) -> None:
    """Write ``model`` to ``path`` (conventionally ``*.safetensors``); tensors are stored as float64 on CPU."""
    model.save(path)


def load_model(path: str | os.PathLike, expect_spec: SkillSpec | None = None) -> TPHSMM:
    """Read a model written by :func:`save_model`; see :meth:`TPHSMM.load`.

    Raises:
        ModelFormatError: unreadable file, another format_version, malformed metadata or tensors, a spec that
            differs from ``expect_spec``, a content hash mismatch, values out of range (names file and field).
    """
    return TPHSMM.load(path, expect_spec=expect_spec)
