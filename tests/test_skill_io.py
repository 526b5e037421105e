"""Save / load of TP-HSMM models: identical outputs after a round trip, clear errors for bad files."""

import json

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from gtn_torch.errors import ModelFormatError
from gtn_torch.skills.io import load_model, save_model
from gtn_torch.skills.synthetic import make_reaching_dataset
from gtn_torch.skills.tp_hsmm import TPHSMM


@pytest.fixture(scope="module")
def fitted():
    ds = make_reaching_dataset(n_demos=4, seed=2, n_test=2)
    return ds, TPHSMM.fit(ds.demos, ds.spec, reg=[1e-5] * 3 + [1e-4] * 3 + [1e-3])


def test_round_trip_gives_identical_outputs(fitted, tmp_path):
    ds, m = fitted
    path = tmp_path / "reach.safetensors"
    save_model(m, path)
    m2 = load_model(path)
    assert m2.spec == m.spec and m2.manifold == m.manifold and m2.dt_s == m.dt_s
    for name in ("mu", "Sigma", "dur_mean", "dur_std", "n_demos", "reg"):
        assert torch.equal(getattr(m2, name), getattr(m, name)), name
    f, x = ds.test_frames[0], ds.test_trajectories[0]
    for b in ds.spec.branches:
        for a, c in zip(m.world_gaussians(f, b), m2.world_gaussians(f, b)):
            assert torch.equal(a, c)
        assert torch.equal(m.log_emission(f, b, x), m2.log_emission(f, b, x))
        assert torch.equal(m.log_duration_pmf(b, 100), m2.log_duration_pmf(b, 100))
    assert torch.equal(m.branch_start_loglik(f, x[0]), m2.branch_start_loglik(f, x[0]))
    # no pickle: the file is plain safetensors with a JSON header
    with safe_open(str(path), framework="pt") as fh:
        meta = json.loads(fh.metadata()["gtn_torch"])
    assert meta["format_version"] == 1 and meta["spec"]["branches"] == ["top", "side"]
    assert len(meta["reg"]) == 7
    m32 = m.to(dtype=torch.float32)
    assert m32.mu.dtype == torch.float32 and m32.n_demos.dtype == torch.long


def _rewrite(path, out, meta_fn=None, drop=None):
    with safe_open(str(path), framework="pt") as fh:
        meta = json.loads(fh.metadata()["gtn_torch"])
        tensors = {k: fh.get_tensor(k) for k in fh.keys() if k != drop}
    if meta_fn:
        meta = meta_fn(meta)
    save_file(tensors, str(out), metadata={"gtn_torch": meta if isinstance(meta, str) else json.dumps(meta)})


def test_bad_files_raise_model_format_error(fitted, tmp_path):
    _, m = fitted
    good = tmp_path / "good.safetensors"
    save_model(m, good)
    cases = {
        "version.safetensors": (dict(meta_fn=lambda d: {**d, "format_version": 2}), "format_version"),
        "nospec.safetensors": (dict(meta_fn=lambda d: {k: v for k, v in d.items() if k != "spec"}), "'spec'"),
        "json.safetensors": (dict(meta_fn=lambda d: "{not json"), "not valid JSON"),
        "manifold.safetensors": (
            dict(meta_fn=lambda d: {**d, "manifold": [{"type": "torus"}]}),
            "'manifold'",
        ),
        "k.safetensors": (
            dict(meta_fn=lambda d: {**d, "spec": {**d["spec"], "components_per_branch": 3}}),
            "do not match",
        ),
        "tensor.safetensors": (dict(drop="Sigma"), "'Sigma'"),
    }
    for name, (kw, field) in cases.items():
        bad = tmp_path / name
        _rewrite(good, bad, **kw)
        with pytest.raises(ModelFormatError) as err:
            load_model(bad)
        assert name in str(err.value) and field in str(err.value), (name, str(err.value))
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00\x01not a model")
    with pytest.raises(ModelFormatError, match="garbage.safetensors"):
        load_model(garbage)
    with pytest.raises(ModelFormatError, match="missing.safetensors"):
        load_model(tmp_path / "missing.safetensors")
    plain = tmp_path / "plain.safetensors"
    save_file({"x": torch.zeros(2)}, str(plain))
    with pytest.raises(ModelFormatError, match="'gtn_torch' is missing"):
        load_model(plain)
