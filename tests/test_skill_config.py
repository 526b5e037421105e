"""configs/skill_model: instantiated by Hydra, the partial fits the same model as TPHSMM.fit's defaults."""

from pathlib import Path

import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from gtn_torch.skills import TPHSMM, make_reaching_dataset

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "skill_model"


def test_tp_hsmm_config_instantiates_the_fit_with_its_defaults():
    cfg = OmegaConf.load(CONFIGS / "tp_hsmm.yaml")
    fit = instantiate(cfg)
    ds = make_reaching_dataset(n_demos=2, n_test=1, T=60, components_per_branch=3, seed=1)
    m = fit(ds.demos, ds.spec)
    ref = TPHSMM.fit(ds.demos, ds.spec)
    assert isinstance(m, TPHSMM) and torch.equal(m.mu, ref.mu) and torch.equal(m.Sigma, ref.Sigma)
    # a config change is a model change
    m2 = instantiate(OmegaConf.merge(cfg, {"shrinkage": 0.0}))(ds.demos, ds.spec)
    assert not torch.equal(m2.Sigma, ref.Sigma)
