"""Shared test set-up: one thread per process (small matrices; the CI machine has 2 cores) and a
shared cache of recorded demonstrations (set GTN_CACHE to reuse one across runs, as .ci/run does)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def demo_cache(tmp_path_factory) -> Path:
    env = os.environ.get("GTN_CACHE")
    return Path(env) if env else tmp_path_factory.mktemp("demo_cache")
