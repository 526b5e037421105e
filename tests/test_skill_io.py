"""Save / load of TP-HSMM models: identical outputs after a round trip, clear errors for bad or tampered files."""

import copy
import json

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.skills import SkillLibrary, retrieve
from gtn_torch.skills.io import load_model, save_model
from gtn_torch.skills.model_file import tensor_digest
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
    for name in ("mu", "Sigma", "chol", "dur_mean", "dur_std", "n_demos", "reg"):
        assert torch.equal(getattr(m2, name), getattr(m, name)), name
    f, x = ds.test_frames[0], ds.test_trajectories[0]
    for b in ds.spec.branches:
        for a, c in zip(m.world_gaussians(f, b), m2.world_gaussians(f, b)):
            assert torch.equal(a, c)
        assert torch.equal(m.log_emission(f, b, x), m2.log_emission(f, b, x))
        assert torch.equal(m.log_duration_pmf(b, 100), m2.log_duration_pmf(b, 100))
    assert torch.equal(m.branch_start_loglik(f, x[0]), m2.branch_start_loglik(f, x[0]))
    # no pickle: the file is plain safetensors with a JSON header naming what the tensors belong to
    with safe_open(str(path), framework="pt") as fh:
        meta = json.loads(fh.metadata()["gtn_torch"])
        stored = {k: fh.get_tensor(k) for k in fh.keys()}
    assert meta["format_version"] == 2 and meta["spec"]["branches"] == ["top", "side"]
    assert meta["branches"] == ["top", "side"] and meta["frames"] == ["start", "object"] and meta["dt_s"] == m.dt_s
    assert meta["sha256"] == tensor_digest(stored) and set(stored) == set(m.state_dict())


def test_state_dict_round_trip_and_dtype(fitted):
    ds, m = fitted
    sd = m.state_dict()
    assert set(sd) == {"mu", "raw_chol", "raw_dur_mean", "raw_dur_std", "n_demos", "reg"}
    m2 = TPHSMM.empty(m.spec, m.manifold, m.dt_s)
    assert not torch.equal(m2.Sigma, m.Sigma)
    m2.load_state_dict(sd)
    for name in ("mu", "Sigma", "dur_mean", "dur_std", "n_demos", "reg"):
        assert torch.equal(getattr(m2, name), getattr(m, name)), name
    f, x = ds.test_frames[0], ds.test_trajectories[0]
    r1, r2 = retrieve(m, "top", f, x[0]), retrieve(m2, "top", f, x[0])
    assert torch.equal(r1.observations, r2.observations)
    # a torch module: parameters, constrained values, float32 copies refused by retrieval with a clear error
    assert isinstance(m, torch.nn.Module) and len(list(m.parameters())) == 4
    assert (m.dur_std > 0).all() and torch.allclose(m.Sigma, m.chol @ m.chol.transpose(-1, -2))
    m32 = copy.deepcopy(m).to(torch.float32)
    assert m32.mu.dtype == torch.float32 and m32.n_demos.dtype == torch.long and m.mu.dtype == torch.float64
    with pytest.raises(GtnInputError, match="float64"):
        retrieve(m32, "top", f, x[0])


def _rewrite(path, out, meta_fn=None, drop=None, tensor_fn=None, rehash=True):
    """Copy a model file changing its metadata and/or tensors (re-hashing the tensors unless told not to)."""
    with safe_open(str(path), framework="pt") as fh:
        meta = json.loads(fh.metadata()["gtn_torch"])
        tensors = {k: fh.get_tensor(k) for k in fh.keys() if k != drop}
    if tensor_fn:
        tensor_fn(tensors)
        if rehash:
            meta["sha256"] = tensor_digest(tensors)
    if meta_fn:
        meta = meta_fn(meta)
    save_file(tensors, str(out), metadata={"gtn_torch": meta if isinstance(meta, str) else json.dumps(meta)})


def _reorder(d):
    return {**d, "spec": {**d["spec"], "branches": d["spec"]["branches"][::-1]}, "branches": d["branches"][::-1]}


def test_bad_files_raise_model_format_error(fitted, tmp_path):
    _, m = fitted
    good = tmp_path / "good.safetensors"
    save_model(m, good)

    def set_(name, fn):
        def apply(t):
            t[name] = fn(t[name].clone())

        return apply

    def zero_quat(mu):
        mu[0, 0, 0, 3:7] = 0.0
        return mu

    def flip_bit(mu):
        mu.view(torch.int64)[0, 0, 0, 0] ^= 1
        return mu

    cases = {
        "version.safetensors": (dict(meta_fn=lambda d: {**d, "format_version": 3}), "format_version"),
        "v1.safetensors": (dict(meta_fn=lambda d: {**d, "format_version": 1}), "learn the skill again"),
        "nospec.safetensors": (dict(meta_fn=lambda d: {k: v for k, v in d.items() if k != "spec"}), "'spec'"),
        "json.safetensors": (dict(meta_fn=lambda d: "{not json"), "not valid JSON"),
        "manifold.safetensors": (dict(meta_fn=lambda d: {**d, "manifold": [{"type": "torus"}]}), "'manifold'"),
        "k.safetensors": (
            dict(meta_fn=lambda d: {**d, "spec": {**d["spec"], "components_per_branch": 3}}),
            "'mu' has shape",
        ),
        "tensor.safetensors": (dict(drop="raw_chol"), "'raw_chol'"),
        "branches.safetensors": (dict(meta_fn=lambda d: {**d, "branches": ["side", "top"]}), "'branches'"),
        "dt.safetensors": (dict(meta_fn=lambda d: {**d, "dt_s": -0.01}), "'dt_s'"),
        "bitflip.safetensors": (dict(tensor_fn=set_("mu", flip_bit), rehash=False), "'sha256'"),
        "nohash.safetensors": (dict(meta_fn=lambda d: {k: v for k, v in d.items() if k != "sha256"}), "'sha256'"),
        "quat.safetensors": (dict(tensor_fn=set_("mu", zero_quat)), "non-unit quaternions"),
        "nan.safetensors": (dict(tensor_fn=set_("raw_chol", lambda t: t.fill_(float("nan")))), "'raw_chol'"),
        "notpd.safetensors": (dict(tensor_fn=set_("raw_chol", lambda t: t.fill_(-800.0))), "positive definite"),
        "dur.safetensors": (dict(tensor_fn=set_("raw_dur_std", lambda t: t.fill_(-800.0))), "'raw_dur_std'"),
        "demos.safetensors": (dict(tensor_fn=set_("n_demos", lambda t: t.fill_(0))), "'n_demos'"),
        "reg.safetensors": (dict(tensor_fn=set_("reg", lambda t: t.fill_(-1.0))), "'reg'"),
    }
    for name, (kw, field) in cases.items():
        bad = tmp_path / name
        _rewrite(good, bad, **kw)
        before = bad.read_bytes()
        with pytest.raises(ModelFormatError) as err:
            load_model(bad)
        assert name in str(err.value) and field in str(err.value), (name, str(err.value))
        assert bad.read_bytes() == before  # loading never changes the file
    # a self-consistent file of another branch order is refused against the expected spec
    reordered = tmp_path / "reordered.safetensors"
    _rewrite(good, reordered, meta_fn=_reorder)
    assert load_model(reordered).branches == ("side", "top")
    with pytest.raises(ModelFormatError, match=r"reordered.safetensors.*'spec'.*branches"):
        load_model(reordered, expect_spec=m.spec)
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


def test_library_refuses_a_model_whose_spec_differs_from_library_json(fitted, tmp_path):
    ds, m = fitted
    lib = SkillLibrary({"reach": ds.spec}, {"reach": m})
    lib.save(tmp_path)
    assert SkillLibrary.load(tmp_path).models["reach"].branches == m.branches
    meta = json.loads((tmp_path / "library.json").read_text())
    meta["skills"]["reach"]["branches"] = meta["skills"]["reach"]["branches"][::-1]
    (tmp_path / "library.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFormatError, match=r"reach.safetensors.*'spec'.*branches"):
        SkillLibrary.load(tmp_path)
